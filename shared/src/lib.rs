//! Shared by every rigstack process: configuration, physics models and analysis.

pub mod can;
pub mod config;
pub mod control;
pub mod emulation;
pub mod ipc;
pub mod linear;
pub mod messages;
pub mod models;
pub mod process;
pub mod realtime;
pub mod recording;
pub mod sampled;
pub mod scenario;
pub mod sim;
pub mod summary;
pub mod tick_owner;

pub use config::{ConfigError, ConfigSource, Override, ReferenceMode, RigConfig};
