"""Frames, quaternions, vehicle parameters and the nominal quadrotor model."""
