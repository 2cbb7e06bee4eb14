"""Numerical reference: golden vectors that other implementations are checked against (SPEC §8)."""
