//! The softtrack plugin ABI: a backend in a shared library, loaded at run time.
//!
//! [`abi`] mirrors `include/softtrack_plugin.h`, the C header plugin authors build against;
//! [`host`] loads a library with libloading, checks it, and adapts it to the Backend trait;
//! [`export`] and [`export_backend!`] turn a Rust Backend into a plugin. The rules of the ABI
//! (who frees what, threads, errors, safe stop, unloading) are in the header.

pub mod abi;
pub mod export;
pub mod host;

pub use export::{CreateRequest, Plugin};
pub use host::{Library, LoadError, PluginBackend};
