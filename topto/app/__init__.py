"""The application layer: ``topto plan`` wiring, the command line, sweeps, reports and figures."""
