"""The experiment engine and the paper's campaigns: flights in bulk, their figures and text."""
