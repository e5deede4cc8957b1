//! The trajectory file, read and checked before anything starts (and before any output
//! is created: neither may be it); the plan is built from the drive's first positions,
//! after the handshake.

use std::path::PathBuf;

use config::Preset;
use controller::plan::Waypoint;

use crate::{AppError, Cli};

/// `--trajectory`'s file and its waypoints, if given.
pub(crate) fn trajectory(
    cli: &Cli,
    preset: &Preset,
) -> Result<Option<(PathBuf, Vec<Waypoint>)>, AppError> {
    let preset = *preset;
    Ok(match &cli.trajectory {
        Some(path) => {
            let waypoints = read_trajectory(path, &preset)?;
            for (flag, out) in [
                ("--record", &cli.record),
                ("--summary-json", &cli.summary_json),
            ] {
                if let Some(out) = out
                    && same_file(path, out)
                {
                    return Err(AppError::Startup(format!(
                        "{flag} {} is the trajectory file --trajectory {}: give each its own",
                        out.display(),
                        path.display()
                    )));
                }
            }
            Some((path.clone(), waypoints))
        }
        None => None,
    })
}

/// Whether two paths name one existing file (device and inode).
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    use std::os::unix::fs::MetadataExt as _;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// The waypoints of a trajectory CSV, read up to `config::input::MAX_TRAJECTORY_BYTES`.
fn read_trajectory(
    path: &std::path::Path,
    preset: &Preset,
) -> Result<Vec<controller::plan::Waypoint>, AppError> {
    let label = path.display().to_string();
    let text = config::input::read_text(path, config::input::MAX_TRAJECTORY_BYTES)
        .map_err(|e| AppError::Startup(format!("--trajectory {e}")))?;
    let names: Vec<&str> = (0..preset.axes())
        .map(|i| preset.drive.axis[i].name())
        .collect();
    controller::plan::parse_csv(&label, &text, &names)
        .map_err(|e| AppError::Startup(format!("--trajectory {e}")))
}
