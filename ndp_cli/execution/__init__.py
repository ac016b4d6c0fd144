"""Running many independent stage calls: a local process pool or a Ray cluster.

A :class:`Task` names a stage function by import path, its keyword arguments
and the folder its artifact goes to. Executors run tasks, skip those whose
artifact already holds the same inputs hash, retry failures a bounded number
of times and record the rest as failed without stopping the others.
"""

from ndp_cli.execution.executor import (
    Executor,
    LocalExecutor,
    RayExecutor,
    Task,
    TaskPool,
    TaskResult,
    make_executor,
)

__all__ = ["Executor", "LocalExecutor", "RayExecutor", "Task", "TaskPool", "TaskResult", "make_executor"]
