//! salsa: SCAND bags to labelled MCAP datasets (see ARCHITECTURE.md).

pub mod bag;
pub mod build;
pub mod calibrate;
pub mod config;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod export;
pub mod geometry;
pub mod label;
pub mod labelling;
pub mod msgs;
pub mod net;
pub mod report;
pub mod serve;

pub use error::{SalsaError, SalsaResult};

pub const TOOL_VERSION: &str = concat!("salsa ", env!("CARGO_PKG_VERSION"));
