//! The `controller` binary's parts: the composition root (which backend) and the
//! child drive process.

pub(crate) mod backend;
pub(crate) mod child;
