//! Benchmarks that the `bench` subcommand runs: measured speed, never asserted in tests.

pub mod speed_error;
