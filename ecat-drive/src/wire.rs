//! The wire: ethercrab's frames on a raw `AF_PACKET` socket, sent and received on the
//! thread that waits for them (feature `bus`).
//!
//! ethercrab's own TX/RX loops (`tx_rx_task`, `tx_rx_task_io_uring`) run on a thread of
//! their own and end for good when a reply comes back after its frame timed out
//! (`PduRx::receive_frame` fails on a slot no longer waiting, and the loop returns the
//! error; ethercrab-rs/ethercrab#293): a single late frame on a loaded machine would
//! take the bus away until the process restarts. [`Wire::block_on`] drives any ethercrab
//! future instead, on the calling thread: poll it (it queues its frames), send what is
//! queued, wait on the socket up to [`POLL_STEP`], hand every frame that arrived to
//! ethercrab, poll again. A reply ethercrab cannot match is counted
//! ([`Wire::unmatched`]) and dropped. The cycle's round trip then waits on no other
//! thread, and nothing on it allocates a buffer: frames are received into [`Wire`]'s
//! own. (ethercrab's per-frame timeout timer still notifies async-io's thread.)
//!
//! The socket never sees our own transmissions, so every frame it reads is a reply: the
//! wire marks each as a first ESC would (the locally administered bit of the source
//! address, by which ethercrab tells replies from its own frames). An emulated bus that
//! returns frames unmarked then needs no relay.

use std::future::Future;
use std::io;
use std::pin::pin;
use std::task::{Context, Poll, Waker};
use std::time::Duration;

use ethercrab::{PduRx, PduTx};

/// The EtherCAT EtherType.
const ETHERCAT: u16 = 0x88A4;

/// Longest wait on the socket between two polls of the future: ethercrab's timeouts
/// are checked when it is polled.
pub const POLL_STEP: Duration = Duration::from_micros(100);

/// Largest Ethernet frame (1500 B payload, header, VLAN tag).
const FRAME_BYTES: usize = 1536;

pub struct Wire {
    fd: libc::c_int,
    tx: PduTx<'static>,
    rx: PduRx<'static>,
    buf: [u8; FRAME_BYTES],
    /// Replies ethercrab could not match to a waiting frame (late, duplicated, foreign).
    unmatched: u64,
    /// Sends that failed (a link down).
    send_errors: u64,
}

impl std::fmt::Debug for Wire {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Wire")
            .field("fd", &self.fd)
            .field("unmatched", &self.unmatched)
            .field("send_errors", &self.send_errors)
            .finish_non_exhaustive()
    }
}

impl Wire {
    /// A raw socket on `interface` for EtherCAT frames (CAP_NET_RAW). The interface
    /// must exist and be up.
    pub fn open(interface: &str, tx: PduTx<'static>, rx: PduRx<'static>) -> io::Result<Self> {
        let name = std::ffi::CString::new(interface)
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "NUL in the name"))?;
        // SAFETY: a NUL-terminated string that outlives the call.
        let index = unsafe { libc::if_nametoindex(name.as_ptr()) };
        if index == 0 {
            return Err(io::Error::last_os_error());
        }
        let protocol = ETHERCAT.to_be();
        // SAFETY: plain system calls on values we own; the fd is closed on every error
        // path below and in Drop.
        unsafe {
            let fd = libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
                libc::c_int::from(protocol),
            );
            if fd < 0 {
                return Err(io::Error::last_os_error());
            }
            let close_with = |e: io::Error| {
                libc::close(fd);
                e
            };
            let addr = libc::sockaddr_ll {
                sll_family: libc::AF_PACKET as u16,
                sll_protocol: protocol,
                sll_ifindex: index as libc::c_int,
                sll_hatype: 0,
                sll_pkttype: 0,
                sll_halen: 0,
                sll_addr: [0; 8],
            };
            if libc::bind(
                fd,
                (&raw const addr).cast(),
                size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            ) < 0
            {
                return Err(close_with(io::Error::last_os_error()));
            }
            // Our own frames are not looped back to us (ethercrab would ignore them, by
            // their source address, but each would cost a wake-up and a read).
            let one: libc::c_int = 1;
            if libc::setsockopt(
                fd,
                libc::SOL_PACKET,
                libc::PACKET_IGNORE_OUTGOING,
                (&raw const one).cast(),
                size_of::<libc::c_int>() as libc::socklen_t,
            ) < 0
            {
                return Err(close_with(io::Error::last_os_error()));
            }
            Ok(Self {
                fd,
                tx,
                rx,
                buf: [0; FRAME_BYTES],
                unmatched: 0,
                send_errors: 0,
            })
        }
    }

    /// Replies ethercrab could not match (late after a timeout, duplicated): dropped.
    pub fn unmatched(&self) -> u64 {
        self.unmatched
    }

    /// Sends that failed.
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }

    /// Runs `fut` (any ethercrab operation) to its end on this thread, sending its
    /// frames and receiving their replies. Its own timeouts bound it.
    pub fn block_on<F: Future>(&mut self, fut: F) -> F::Output {
        let mut fut = pin!(fut);
        let mut cx = Context::from_waker(Waker::noop());
        loop {
            if let Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
                return v;
            }
            self.send_queued();
            if self.wait(POLL_STEP) {
                self.receive_all();
            }
        }
    }

    /// Runs `fut` as [`Wire::block_on`] does, but gives up after `limit`: `None` then,
    /// and the future is dropped (ethercrab releases its frame; a reply that comes later
    /// is counted in [`Wire::unmatched`]). For the cyclic exchange, whose bound is the
    /// preset's `pdu_timeout_ms`, shorter than the start-up's.
    pub fn block_on_within<F: Future>(&mut self, fut: F, limit: Duration) -> Option<F::Output> {
        let deadline = std::time::Instant::now() + limit;
        let mut fut = pin!(fut);
        let mut cx = Context::from_waker(Waker::noop());
        loop {
            if let Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
                return Some(v);
            }
            self.send_queued();
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return None;
            }
            if self.wait(left.min(POLL_STEP)) {
                self.receive_all();
            }
        }
    }

    fn send_queued(&mut self) {
        let fd = self.fd;
        let mut failed = 0;
        while let Some(frame) = self.tx.next_sendable_frame() {
            let sent = frame.send_blocking(|bytes| {
                // SAFETY: `bytes` is valid for its length during the call.
                let n = unsafe { libc::send(fd, bytes.as_ptr().cast(), bytes.len(), 0) };
                if n < 0 {
                    Err(ethercrab::error::Error::SendFrame)
                } else {
                    Ok(n as usize)
                }
            });
            if sent.is_err() {
                // ethercrab puts the frame back as sendable, first in line: trying again
                // here would spin on it (a link down fails every send). The next poll
                // of the future checks its timeout, the caller's bound ends it.
                failed += 1;
                break;
            }
        }
        self.send_errors += failed;
    }

    /// Waits until a frame can be read, at most `step`.
    fn wait(&self, step: Duration) -> bool {
        let mut pfd = libc::pollfd {
            fd: self.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: step.as_nanos() as libc::c_long,
        };
        debug_assert!(step < Duration::from_secs(1), "tv_nsec holds less than 1 s");
        // SAFETY: one pollfd we own; no signal mask change.
        let r = unsafe { libc::ppoll(&raw mut pfd, 1, &raw const ts, std::ptr::null()) };
        if r > 0 && pfd.revents & libc::POLLERR != 0 {
            // A pending socket error (the link went down) keeps ppoll returning at once:
            // read it to clear it, and wait the step out so that the caller does not
            // spin.
            let mut err: libc::c_int = 0;
            let mut len = size_of::<libc::c_int>() as libc::socklen_t;
            // SAFETY: our fd, an int and its length.
            unsafe {
                libc::getsockopt(
                    self.fd,
                    libc::SOL_SOCKET,
                    libc::SO_ERROR,
                    (&raw mut err).cast(),
                    &raw mut len,
                );
            }
            std::thread::sleep(step);
            return false;
        }
        r > 0 && pfd.revents & libc::POLLIN != 0
    }

    fn receive_all(&mut self) {
        loop {
            // SAFETY: our buffer, its length.
            let n = unsafe {
                libc::recv(
                    self.fd,
                    self.buf.as_mut_ptr().cast(),
                    self.buf.len(),
                    libc::MSG_DONTWAIT,
                )
            };
            if n <= 0 {
                return;
            }
            // Every frame read here is a reply: the socket does not see our own
            // transmissions (PACKET_IGNORE_OUTGOING). A real first ESC marks the source
            // address as locally administered, and ethercrab drops replies without the
            // mark as its own frames; an emulated ESC may not mark them, so the wire
            // does (on a real bus the bit is already set).
            if n > 6 {
                self.buf[6] |= 0x02;
            }
            if self.rx.receive_frame(&self.buf[..n as usize]).is_err() {
                self.unmatched += 1;
            }
        }
    }
}

impl Drop for Wire {
    fn drop(&mut self) {
        // SAFETY: our fd, closed once.
        unsafe {
            libc::close(self.fd);
        }
    }
}
