//! Shared by every rigstack process: configuration, physics models and analysis.

pub mod config;
pub mod emulation;
pub mod linear;
pub mod sampled;

pub use config::{ConfigError, ConfigSource, Override, ReferenceMode, RigConfig};
