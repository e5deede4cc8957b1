//! Every file the controller and `tdcctl` read from a user goes through here: opened
//! without blocking (a FIFO or a device would otherwise hang the open or the read past
//! every signal but SIGKILL), refused at once unless it is a regular file, refused by
//! its size before a byte is read, and read to at most its limit (a file that grows
//! while it is read is refused too).

use std::fs::File;
use std::io::Read as _;
use std::os::unix::fs::{FileTypeExt as _, OpenOptionsExt as _};
use std::path::Path;

/// Largest input file of any kind but a preset (trajectory CSVs, sweep tables, the
/// recordings `tdcctl replay` reads), bytes. Presets have their own, smaller limit
/// ([`crate::Source::MAX_BYTES`]).
pub const MAX_BYTES: u64 = 1 << 30;

/// Largest trajectory file, bytes: 32 MiB holds far more waypoints than a plan takes.
pub const MAX_TRAJECTORY_BYTES: u64 = 32 << 20;

/// Why an input file is not read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InputError {
    #[error("{file}: cannot read: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: {kind}, not a regular file: refused")]
    NotRegular { file: String, kind: &'static str },
    #[error("{file}: larger than {limit} bytes ({size}): refused")]
    TooLarge { file: String, size: u64, limit: u64 },
    #[error("{file}: not UTF-8 text (byte {at})")]
    NotText { file: String, at: usize },
}

/// What a file that is not a regular one is, for the error.
fn kind_of(t: std::fs::FileType) -> &'static str {
    if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_dir() {
        "a directory"
    } else {
        "not a file"
    }
}

/// Opens `path` for reading without blocking and checks that it is a regular file of at
/// most `limit` bytes; its size.
pub fn open_regular(path: &Path, limit: u64) -> Result<(File, u64), InputError> {
    let file_name = || path.display().to_string();
    let io = |source| InputError::Io {
        file: file_name(),
        source,
    };
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.file_type().is_file() {
        return Err(InputError::NotRegular {
            file: file_name(),
            kind: kind_of(meta.file_type()),
        });
    }
    if meta.len() > limit {
        return Err(InputError::TooLarge {
            file: file_name(),
            size: meta.len(),
            limit,
        });
    }
    Ok((file, meta.len()))
}

/// The bytes of the regular file `path`, at most `limit` of them.
pub fn read_bounded(path: &Path, limit: u64) -> Result<Vec<u8>, InputError> {
    let (file, size) = open_regular(path, limit)?;
    let mut bytes = Vec::with_capacity(size as usize);
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|source| InputError::Io {
            file: path.display().to_string(),
            source,
        })?;
    if bytes.len() as u64 > limit {
        return Err(InputError::TooLarge {
            file: path.display().to_string(),
            size: bytes.len() as u64,
            limit,
        });
    }
    Ok(bytes)
}

/// The UTF-8 text of the regular file `path`, at most `limit` bytes.
pub fn read_text(path: &Path, limit: u64) -> Result<String, InputError> {
    String::from_utf8(read_bounded(path, limit)?).map_err(|e| InputError::NotText {
        file: path.display().to_string(),
        at: e.utf8_error().valid_up_to(),
    })
}

/// Whether `path`, if it exists, is something a recording or report may not be written
/// to: a FIFO, a socket, a directory or a block device (writing would block or fail
/// late). `/dev/null` and other character devices are accepted: writes to them finish.
pub fn refuse_as_output(path: &Path) -> Result<(), InputError> {
    match std::fs::metadata(path) {
        Ok(m) => {
            let t = m.file_type();
            if t.is_file() || t.is_char_device() {
                Ok(())
            } else {
                Err(InputError::NotRegular {
                    file: path.display().to_string(),
                    kind: kind_of(t),
                })
            }
        }
        Err(_) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("tdc-input-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn a_fifo_a_device_or_a_directory_is_refused_at_once_by_name() {
        let fifo = tmp("fifo");
        let _ = std::fs::remove_file(&fifo);
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        assert!(made.expect("mkfifo").success());
        let e = read_text(&fifo, MAX_BYTES).unwrap_err().to_string();
        assert!(e.contains("fifo: a FIFO, not a regular file"), "{e}");
        assert!(refuse_as_output(&fifo).is_err());
        std::fs::remove_file(&fifo).unwrap();
        let e = read_bounded(Path::new("/dev/zero"), MAX_BYTES).unwrap_err();
        assert!(
            e.to_string().starts_with("/dev/zero: a character device"),
            "{e}"
        );
        let e = read_bounded(&std::env::temp_dir(), MAX_BYTES).unwrap_err();
        assert!(e.to_string().contains("a directory"), "{e}");
        assert!(refuse_as_output(Path::new("/dev/null")).is_ok());
    }

    #[test]
    fn a_file_over_its_limit_is_refused_by_its_size_and_one_within_is_read() {
        let f = tmp("big");
        std::fs::write(&f, [b'a'; 100]).unwrap();
        let e = read_text(&f, 99).unwrap_err().to_string();
        assert!(e.ends_with("larger than 99 bytes (100): refused"), "{e}");
        assert_eq!(read_text(&f, 100).unwrap().len(), 100);
        std::fs::write(&f, [0xff, b'a']).unwrap();
        assert!(matches!(
            read_text(&f, 100),
            Err(InputError::NotText { at: 0, .. })
        ));
        std::fs::remove_file(&f).unwrap();
    }
}
