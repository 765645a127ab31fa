"""The wire shared by every process: payloads and key expressions, JSON Schemas, the Zenoh config helper,
the embedded router, the fixed-rate loop and the CLI argument types."""
