"""Shared floor: airframe, flight model, trim and linearisation, packets, settings, logging."""
