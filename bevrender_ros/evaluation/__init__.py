"""Offline evaluation: replay recordings through the localizer core, the paper's metrics, plots."""
