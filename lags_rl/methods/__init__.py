"""Exploration methods (policies over the simulator)."""
