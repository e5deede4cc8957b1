//! # lab: the offline work on the controller
//!
//! Everything that runs the controller's laws off the service, on the simulator or on a
//! recording, and the soak of the service itself; `tdcctl` reaches each through its
//! subcommand of the same name, each module's `run` taking that subcommand's arguments:
//!
//! - [`sim`]: a preset run offline on the in-process simulator, every cycle kept, and
//!   the quantities of eq. (12), (14) and (20);
//! - [`analysis`]: Welch spectra, frequency responses, the chattering and noise
//!   measures;
//! - [`reproduce`]: the paper's experiments into a report (`tdcctl reproduce`);
//! - [`tune`]: section 3.3's tuning (`tdcctl tune`);
//! - [`sweep`]: grids of preset keys, shards and their merge (`tdcctl sweep`,
//!   `tdcctl sweep-merge`);
//! - [`replay`]: the law over a recording's inputs (`tdcctl replay`);
//! - [`soak`]: a hardware-free soak of a serving controller and plant-sim over
//!   iceoryx2 (`tdcctl soak`);
//! - [`figure`]: SVG figures (plotters); [`offline`]: the preset an offline tool starts
//!   from, progress, workers.

pub mod analysis;
pub mod figure;
pub mod offline;
pub mod replay;
pub mod reproduce;
pub mod sim;
pub mod soak;
pub mod sweep;
pub mod tune;
