//! MAVLink component (dialect bindings, connections, telemetry).
