"""Ground station: telemetry, tlog, true coverage error E(t) and figures."""
