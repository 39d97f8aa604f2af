"""Plots (matplotlib, PNG bytes) and self-contained HTML reports."""
