//! The `controller` binary's parts: its command line, which backend, the child drive
//! process, the trajectory file, the outputs, the e-stop, the loop thread and the
//! ending.

pub(crate) mod backend;
pub(crate) mod child;
pub(crate) mod cli;
pub(crate) mod control;
pub(crate) mod ending;
pub(crate) mod estop;
pub(crate) mod input;
pub(crate) mod outputs;
