//! The operator's stop and e-stop, on a path nothing else on the machine can take away.
//!
//! The service's own stop and e-stop go over iceoryx2, which needs a new node (a shared
//! counter every user of the prefix can write) and a free client slot (which stuck
//! clients can hold). This path needs neither: a Unix stream socket in a directory only
//! the controller's user can enter, and the peer's credentials checked by the kernel
//! (`SO_PEERCRED`) against that user (or root) on every connection.
//!
//! - `estop` raises the same flag as SIGUSR1 and the iceoryx2 e-stop: the immediate safe
//!   output, latched.
//! - `stop` raises the same flag as SIGINT: a controlled stop, then the drive disabled
//!   and the controller ends (`interrupted`).
//!
//! The socket is `<dir>/<prefix>.sock`, where `<dir>` is `TDC_RUNTIME_DIR` if set, else
//! `/run/tdc` for root and `$XDG_RUNTIME_DIR/tdc` (or `/tmp/tdc-<uid>`) for other users.
//! The controller creates `<dir>` with mode 0700 and refuses to serve, naming the path
//! and its owner, when it is not a directory owned by this user with no access for
//! others; a client refuses to talk to a socket whose directory another user owns.
//!
//! One request per connection: a line (`estop` or `stop`, at most 16 bytes) within
//! a second, answered `ok <what>` or `refused <why>`. The flag is raised before the
//! answer is written, so a client that dies after sending still stops the controller.

use std::io::{Read as _, Write as _};
use std::os::unix::fs::{DirBuilderExt as _, MetadataExt as _, PermissionsExt as _};
use std::os::unix::io::AsRawFd as _;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The longest request line, bytes.
const MAX_REQUEST: usize = 16;
/// How long a connection may take to send its request.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(1);

/// Why the operator's path cannot be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum OperatorError {
    /// The directory is not this user's alone.
    #[error(
        "{path}: owned by uid {owner} with mode {mode:o}; the operator's socket needs a \
         directory owned by uid {expected} that no other user can enter"
    )]
    Unsafe {
        path: PathBuf,
        owner: u32,
        mode: u32,
        expected: u32,
    },
    /// A file-system or socket call failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The prefix cannot name a socket file.
    #[error("service prefix {0:?}: must be letters, digits, '-', '_' or '.', 1 to 64 of them")]
    Prefix(String),
    /// A live controller already answers on the prefix's socket.
    #[error(
        "another controller is running on service prefix {prefix} (its operator socket {path} answers)"
    )]
    Taken { prefix: String, path: PathBuf },
    /// The controller refused or did not understand the request.
    #[error("the controller answered {0:?}")]
    Refused(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OperatorError + '_ {
    move |source| OperatorError::Io {
        path: path.to_owned(),
        source,
    }
}

fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The directory of the operator's sockets for this user.
pub fn runtime_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("TDC_RUNTIME_DIR") {
        return PathBuf::from(dir);
    }
    let uid = euid();
    if uid == 0 {
        return PathBuf::from("/run/tdc");
    }
    match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(dir) => Path::new(&dir).join("tdc"),
        None => PathBuf::from(format!("/tmp/tdc-{uid}")),
    }
}

/// The socket of `prefix` in `dir`.
pub fn socket_path(dir: &Path, prefix: &str) -> Result<PathBuf, OperatorError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 64
        && prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !prefix.starts_with('.');
    if !ok {
        return Err(OperatorError::Prefix(prefix.to_owned()));
    }
    Ok(dir.join(format!("{prefix}.sock")))
}

/// `dir` is a directory owned by `uid`, with no access for group or others.
fn check_private(dir: &Path, uid: u32) -> Result<(), OperatorError> {
    let meta = std::fs::symlink_metadata(dir).map_err(io(dir))?;
    let mode = meta.permissions().mode() & 0o7777;
    if !meta.is_dir() || meta.uid() != uid || mode & 0o077 != 0 {
        return Err(OperatorError::Unsafe {
            path: dir.to_owned(),
            owner: meta.uid(),
            mode,
            expected: uid,
        });
    }
    Ok(())
}

/// The listening end, in the controller. Dropping it removes the socket file.
#[derive(Debug)]
pub struct OperatorSocket {
    path: PathBuf,
    closed: Arc<AtomicBool>,
}

impl OperatorSocket {
    /// Opens `<dir>/<prefix>.sock` and serves it on a thread of its own: `estop` raises
    /// `estop`, `stop` raises `stop`. A socket file left by a controller that died is
    /// replaced; one a live controller answers on is refused (two controllers on one
    /// prefix).
    pub fn serve(
        dir: &Path,
        prefix: &str,
        stop: Arc<AtomicBool>,
        estop: Arc<AtomicBool>,
    ) -> Result<Self, OperatorError> {
        let uid = euid();
        let path = socket_path(dir, prefix)?;
        match std::fs::DirBuilder::new().mode(0o700).create(dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(io(dir)(e)),
        }
        check_private(dir, uid)?;
        if path.exists() {
            if UnixStream::connect(&path).is_ok() {
                return Err(OperatorError::Taken {
                    prefix: prefix.to_owned(),
                    path,
                });
            }
            std::fs::remove_file(&path).map_err(io(&path))?;
        }
        let listener = UnixListener::bind(&path).map_err(io(&path))?;
        let closed = Arc::new(AtomicBool::new(false));
        let thread_closed = Arc::clone(&closed);
        std::thread::Builder::new()
            .name("operator".into())
            .spawn(move || {
                for conn in listener.incoming() {
                    if thread_closed.load(Ordering::Relaxed) {
                        break;
                    }
                    if let Ok(conn) = conn {
                        answer(conn, uid, &stop, &estop);
                    }
                }
            })
            .map_err(io(&path))?;
        Ok(Self { path, closed })
    }

    /// The socket's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for OperatorSocket {
    fn drop(&mut self) {
        self.closed.store(true, Ordering::Relaxed);
        // Wake the accept so that the thread sees `closed` and ends, then remove the file.
        let _ = UnixStream::connect(&self.path);
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The uid of the peer, from the kernel.
fn peer_uid(conn: &UnixStream) -> Option<u32> {
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: `cred` and `len` are valid for writes of the sizes given, and the fd is
    // an open socket for the duration of the call.
    let rc = unsafe {
        libc::getsockopt(
            conn.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&raw mut cred).cast(),
            &raw mut len,
        )
    };
    (rc == 0).then_some(cred.uid)
}

fn answer(mut conn: UnixStream, owner: u32, stop: &AtomicBool, estop: &AtomicBool) {
    let reply = |conn: &mut UnixStream, text: &str| {
        let _ = conn.write_all(text.as_bytes());
    };
    match peer_uid(&conn) {
        Some(uid) if uid == owner || uid == 0 => {}
        Some(uid) => return reply(&mut conn, &format!("refused uid {uid} is not the owner\n")),
        None => return reply(&mut conn, "refused no peer credentials\n"),
    }
    let _ = conn.set_read_timeout(Some(REQUEST_TIMEOUT));
    let mut buf = [0u8; MAX_REQUEST];
    let mut len = 0;
    while len < buf.len() && !buf[..len].contains(&b'\n') {
        match conn.read(&mut buf[len..]) {
            Ok(0) | Err(_) => break,
            Ok(n) => len += n,
        }
    }
    let request = std::str::from_utf8(&buf[..len]).unwrap_or("").trim();
    match request {
        "estop" => {
            estop.store(true, Ordering::SeqCst);
            reply(&mut conn, "ok estop\n");
        }
        "stop" => {
            stop.store(true, Ordering::SeqCst);
            reply(&mut conn, "ok stop\n");
        }
        _ => reply(&mut conn, "refused unknown request (estop, stop)\n"),
    }
}

/// What a client asks on the operator's path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// The immediate safe output, latched (as SIGUSR1).
    Estop,
    /// A controlled stop, then the drive disabled and the controller ended (as SIGINT).
    Stop,
}

impl Request {
    fn line(self) -> &'static str {
        match self {
            Request::Estop => "estop\n",
            Request::Stop => "stop\n",
        }
    }
}

/// Sends `request` to the controller serving `prefix`, after checking that the socket's
/// directory is this user's (or, for root, root's) alone. `Ok` once the controller has
/// raised the flag.
pub fn send(dir: &Path, prefix: &str, request: Request) -> Result<(), OperatorError> {
    let path = socket_path(dir, prefix)?;
    check_private(dir, euid())?;
    let mut conn = UnixStream::connect(&path).map_err(io(&path))?;
    conn.set_read_timeout(Some(REQUEST_TIMEOUT * 2))
        .map_err(io(&path))?;
    conn.write_all(request.line().as_bytes())
        .map_err(io(&path))?;
    let mut buf = [0u8; 64];
    let mut len = 0;
    while len < buf.len() {
        match conn.read(&mut buf[len..]) {
            Ok(0) => break,
            Ok(n) => len += n,
            Err(e) => return Err(io(&path)(e)),
        }
        if buf[..len].contains(&b'\n') {
            break;
        }
    }
    let answer = String::from_utf8_lossy(&buf[..len]).trim().to_owned();
    if answer.starts_with("ok ") {
        Ok(())
    } else {
        Err(OperatorError::Refused(answer))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("tdc-op-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn estop_and_stop_raise_their_flags_and_nothing_else() {
        let d = dir("flags");
        let (stop, estop) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicBool::new(false)),
        );
        let socket =
            OperatorSocket::serve(&d, "p1", Arc::clone(&stop), Arc::clone(&estop)).expect("serve");
        assert_eq!(
            std::fs::metadata(&d).unwrap().permissions().mode() & 0o777,
            0o700
        );
        send(&d, "p1", Request::Estop).expect("estop");
        assert!(estop.load(Ordering::SeqCst));
        assert!(!stop.load(Ordering::SeqCst));
        send(&d, "p1", Request::Stop).expect("stop");
        assert!(stop.load(Ordering::SeqCst));
        // A request the controller does not know is refused by name.
        let mut c = UnixStream::connect(socket.path()).unwrap();
        c.write_all(b"reboot\n").unwrap();
        let mut s = String::new();
        c.read_to_string(&mut s).unwrap();
        assert!(s.starts_with("refused unknown request"), "{s}");
        let path = socket.path().to_owned();
        drop(socket);
        assert!(!path.exists(), "the socket file is removed");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_directory_others_can_enter_is_refused_by_name() {
        let d = dir("open");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).unwrap();
        let flag = || Arc::new(AtomicBool::new(false));
        let err = OperatorSocket::serve(&d, "p", flag(), flag()).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains(&d.display().to_string()) && text.contains("mode 777"),
            "{text}"
        );
        assert!(matches!(
            send(&d, "p", Request::Estop),
            Err(OperatorError::Unsafe { .. })
        ));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_second_controller_on_the_prefix_is_refused_and_a_dead_ones_socket_replaced() {
        let d = dir("second");
        let flag = || Arc::new(AtomicBool::new(false));
        let first = OperatorSocket::serve(&d, "p", flag(), flag()).expect("first");
        let err = OperatorSocket::serve(&d, "p", flag(), flag()).unwrap_err();
        assert!(
            err.to_string()
                .contains("another controller is running on service prefix p"),
            "{err}"
        );
        drop(first);
        // A socket file with nobody behind it (a controller killed with SIGKILL).
        drop(UnixListener::bind(socket_path(&d, "p").unwrap()).unwrap());
        let estop = flag();
        let _again = OperatorSocket::serve(&d, "p", flag(), Arc::clone(&estop)).expect("again");
        send(&d, "p", Request::Estop).expect("estop");
        assert!(estop.load(Ordering::SeqCst));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_prefix_that_is_not_a_file_name_is_refused() {
        for bad in ["", "../x", "a/b", ".hidden", &"x".repeat(65)] {
            assert!(
                matches!(
                    socket_path(Path::new("/tmp"), bad),
                    Err(OperatorError::Prefix(_))
                ),
                "{bad:?}"
            );
        }
    }
}
