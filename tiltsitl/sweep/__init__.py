"""Sweeps: one mission flown by many vehicles whose parameters vary, on the batch core."""
