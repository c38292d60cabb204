"""Plots (matplotlib, Agg backend); one module per stage."""
