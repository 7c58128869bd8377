"""Operators: thin wrappers over addon/ functions."""
