"""The generic experiment pipeline: any grid of run specs, trained, evaluated and tabulated."""
