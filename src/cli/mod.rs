//! Subcommand front ends of the binary that are too long for `main.rs`: each turns parsed
//! arguments into library calls and prints the answer (text with units, or JSON).

pub mod bench;
pub mod calibrate;
pub mod coupled;
pub mod forecast;
pub mod plan;
