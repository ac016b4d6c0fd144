"""Pipelines over every stage: ``ndp demo`` runs the whole chain, each stage as a plain function reading
only the previous stage's artifact."""
