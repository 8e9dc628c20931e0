"""Run directories and what is done with a recorded flight: read, report, plot, replay."""
