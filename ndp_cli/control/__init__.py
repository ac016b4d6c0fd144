"""Control: the NMPC with a predicted disturbance sequence, its references and the throttle map.

- :mod:`ndp_cli.control.nmpc`: :class:`~ndp_cli.control.nmpc.Nmpc` (one per vehicle) and its options.
- :mod:`ndp_cli.control.ocp`, :mod:`ndp_cli.control.codegen`, :mod:`ndp_cli.control.qp`: the OCP as
  CasADi functions, compiled to C, and the box-constrained Riccati active-set QP solver.
- :mod:`ndp_cli.control.trajectory`, :mod:`ndp_cli.control.flatness`, :mod:`ndp_cli.control.reference`:
  minimum-snap trajectories, differential flatness and the trajectory server.
- :mod:`ndp_cli.control.hover_throttle`: thrust (N) to PX4 throttle, online or from a static calibration.
- :mod:`ndp_cli.control.closed_loop`: an in-process closed loop on the nominal model.

Modules import CasADi where they need it; importing this package is cheap.
"""
