"""Disturbance labels: measured minus nominal force, and the relative features."""
