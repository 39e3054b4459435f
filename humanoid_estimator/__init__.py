"""Floating-base state estimation for humanoid robots."""

__version__ = '0.1.0'
