//! The bus: a small trait with two implementations, a SocketCAN raw socket
//! ([`SocketCanBus`], the `socketcan` crate) and an in-memory pair of
//! connected ends ([`MemoryBus`]) with fault injection for tests.
//!
//! Neither allocates per frame: frames are `Copy`, the socket reads into a
//! stack `can_frame`, and the memory bus's queues are allocated once.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use thiserror::Error;

use super::{CanFrame, FrameKind, error_class};

/// What the I/O process and the peer need of a CAN bus.
pub trait CanBus {
    /// Queues one frame for transmission.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// The next received frame, waiting at most `timeout`; `None` when
    /// none came in time. A zero timeout only takes what is already there.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError>;
}

impl<B: CanBus + ?Sized> CanBus for &mut B {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        (**self).recv_timeout(timeout)
    }
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        (**self).recv_timeout(timeout)
    }
}

#[derive(Debug, Error)]
pub enum BusError {
    #[error("CAN interface {iface}: {what}")]
    Io {
        iface: String,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("CAN frame cannot be built: {0}")]
    Frame(String),
    #[error("the other end of the in-memory bus is gone")]
    Closed,
}

// ---------------------------------------------------------------- SocketCAN

/// A raw SocketCAN socket on one interface (`can0`, `vcan0`, ...), with
/// error frames enabled. Non-blocking underneath; [`CanBus::recv_timeout`]
/// waits with `ppoll`, which keeps sub-millisecond timeouts (a 1 kHz tick's
/// window is shorter than poll's millisecond resolution).
pub struct SocketCanBus {
    socket: socketcan::CanSocket,
    iface: String,
}

impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanBus")
            .field("iface", &self.iface)
            .finish()
    }
}

impl SocketCanBus {
    pub fn open(iface: &str) -> Result<Self, BusError> {
        use socketcan::{Socket, SocketOptions};
        let io = |what: &'static str| {
            let iface = iface.to_owned();
            move |source| BusError::Io {
                iface,
                what,
                source,
            }
        };
        let socket = socketcan::CanSocket::open(iface).map_err(io("open"))?;
        socket
            .set_error_filter_accept_all()
            .map_err(io("enable error frames"))?;
        socket
            .set_nonblocking(true)
            .map_err(io("set non-blocking"))?;
        Ok(SocketCanBus {
            socket,
            iface: iface.to_owned(),
        })
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }

    fn io_error(&self, what: &'static str, source: std::io::Error) -> BusError {
        BusError::Io {
            iface: self.iface.clone(),
            what,
            source,
        }
    }

    /// Reads one frame if one is queued.
    fn try_read(&self) -> Result<Option<CanFrame>, BusError> {
        match self.socket.read_raw_frame() {
            Ok(raw) => Ok(Some(from_raw(&raw))),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(self.io_error("read", e)),
        }
    }

    /// Waits until the socket is readable or `timeout` passed.
    fn wait_readable(&self, timeout: Duration) -> Result<(), BusError> {
        use std::os::fd::AsRawFd;
        let mut pfd = libc::pollfd {
            fd: self.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask; ppoll
        // only writes `revents` of the array it is given.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if rc < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(self.io_error("poll", e));
            }
        }
        Ok(())
    }
}

/// Converts a kernel `can_frame`.
fn from_raw(raw: &libc::can_frame) -> CanFrame {
    let word = raw.can_id;
    let dlc = raw.can_dlc.min(8);
    let mut data = [0u8; 8];
    data[..usize::from(dlc)].copy_from_slice(&raw.data[..usize::from(dlc)]);
    if word & libc::CAN_ERR_FLAG != 0 {
        return CanFrame::error(word & libc::CAN_ERR_MASK, raw.data);
    }
    let extended = word & libc::CAN_EFF_FLAG != 0;
    let id = if extended {
        word & libc::CAN_EFF_MASK
    } else {
        word & libc::CAN_SFF_MASK
    };
    let kind = if word & libc::CAN_RTR_FLAG != 0 {
        FrameKind::Remote
    } else {
        FrameKind::Data
    };
    CanFrame {
        id,
        extended,
        kind,
        dlc,
        data,
    }
}

fn to_socketcan(frame: &CanFrame) -> Result<socketcan::CanFrame, BusError> {
    use socketcan::{EmbeddedFrame, ExtendedId, Id, StandardId};
    let bad = || BusError::Frame(format!("{frame:?}"));
    if frame.kind == FrameKind::Error {
        let e = socketcan::CanErrorFrame::new_error(frame.id & error_class::MASK, &frame.data)
            .map_err(|e| BusError::Frame(e.to_string()))?;
        return Ok(e.into());
    }
    let id: Id = if frame.extended {
        ExtendedId::new(frame.id).ok_or_else(bad)?.into()
    } else {
        let short = u16::try_from(frame.id).map_err(|_| bad())?;
        StandardId::new(short).ok_or_else(bad)?.into()
    };
    match frame.kind {
        FrameKind::Remote => {
            socketcan::CanFrame::new_remote(id, usize::from(frame.dlc.min(8))).ok_or_else(bad)
        }
        _ => socketcan::CanFrame::new(id, frame.payload()).ok_or_else(bad),
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        use socketcan::Socket;
        let f = to_socketcan(frame)?;
        self.socket
            .write_frame(&f)
            .map_err(|e| self.io_error("write", e))
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        if let Some(f) = self.try_read()? {
            return Ok(Some(f));
        }
        if timeout.is_zero() {
            return Ok(None);
        }
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.wait_readable(deadline - now)?;
            if let Some(f) = self.try_read()? {
                return Ok(Some(f));
            }
        }
    }
}

// ---------------------------------------------------------------- in memory

/// Frames an end's receive queue holds before it overruns (like a
/// controller's receive FIFO; an overrun drops the new frame and counts it).
pub const MEMORY_BUS_DEPTH: usize = 4096;

#[derive(Debug)]
struct Queue {
    frames: VecDeque<CanFrame>,
    overruns: u64,
}

#[derive(Debug)]
struct Link {
    queues: Mutex<([Queue; 2], [bool; 2])>,
    ready: Condvar,
}

/// A frame rule of an end's fault plan.
#[derive(Debug, Clone, Copy)]
enum Rule {
    /// Drop the next `count` frames with this id.
    Drop { id: u32, count: u32 },
    /// Send the next frame with this id with this DLC instead.
    Dlc { id: u32, dlc: u8 },
}

/// One end of an in-memory CAN bus. [`MemoryBus::pair`] makes two connected
/// ends; each receives what the other sends, in order, deterministically.
/// Works within one thread (`recv_timeout(ZERO)`) or across two.
#[derive(Debug)]
pub struct MemoryBus {
    link: Arc<Link>,
    side: usize,
    rules: Vec<Rule>,
    dropped: u64,
}

/// Rules an end can hold at once (allocated once, never on the frame path).
const MAX_RULES: usize = 16;

impl MemoryBus {
    pub fn pair() -> (MemoryBus, MemoryBus) {
        let queue = || Queue {
            frames: VecDeque::with_capacity(MEMORY_BUS_DEPTH),
            overruns: 0,
        };
        let link = Arc::new(Link {
            queues: Mutex::new(([queue(), queue()], [true, true])),
            ready: Condvar::new(),
        });
        let end = |side| MemoryBus {
            link: Arc::clone(&link),
            side,
            rules: Vec::with_capacity(MAX_RULES),
            dropped: 0,
        };
        (end(0), end(1))
    }

    fn lock(&self) -> MutexGuard<'_, ([Queue; 2], [bool; 2])> {
        // A panicking holder cannot leave a queue half-written (push and pop
        // are whole), so a poisoned lock is still consistent.
        self.link
            .queues
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn push_rule(&mut self, rule: Rule) {
        if self.rules.len() < MAX_RULES {
            self.rules.push(rule);
        }
    }

    /// Fault injection: the next `count` frames with identifier `id` that
    /// this end sends are lost.
    pub fn drop_next(&mut self, id: u32, count: u32) {
        if count == 0 {
            return;
        }
        self.push_rule(Rule::Drop { id, count });
    }

    /// Fault injection: the next frame with identifier `id` that this end
    /// sends goes out with `dlc` data bytes (payload truncated or zero-padded).
    pub fn corrupt_dlc_next(&mut self, id: u32, dlc: u8) {
        self.push_rule(Rule::Dlc { id, dlc });
    }

    /// Fault injection: the other end receives an error frame with these
    /// class bits now, as if its controller reported a bus error.
    pub fn inject_error_frame(&mut self, class: u32) {
        self.deliver(CanFrame::error(class, [0; 8]));
    }

    /// Frames this end's fault plan dropped.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Frames this end could not receive because its queue was full.
    pub fn overruns(&self) -> u64 {
        self.lock().0[self.side].overruns
    }

    /// Frames waiting at this end.
    pub fn pending(&self) -> usize {
        self.lock().0[self.side].frames.len()
    }

    fn deliver(&self, frame: CanFrame) {
        let mut guard = self.lock();
        let queue = &mut guard.0[1 - self.side];
        if queue.frames.len() >= MEMORY_BUS_DEPTH {
            queue.overruns += 1;
        } else {
            queue.frames.push_back(frame);
        }
        drop(guard);
        self.link.ready.notify_all();
    }

    /// Applies the fault plan; None when the frame is dropped.
    fn faulted(&mut self, frame: &CanFrame) -> Option<CanFrame> {
        let mut out = *frame;
        let mut i = 0;
        while i < self.rules.len() {
            match &mut self.rules[i] {
                Rule::Drop { id, count } if *id == frame.id && frame.kind == FrameKind::Data => {
                    *count -= 1;
                    if *count == 0 {
                        self.rules.remove(i);
                    }
                    self.dropped += 1;
                    return None;
                }
                Rule::Dlc { id, dlc } if *id == frame.id && frame.kind == FrameKind::Data => {
                    out = CanFrame::with_dlc(out.id, out.extended, *dlc, out.data);
                    self.rules.remove(i);
                    continue;
                }
                _ => {}
            }
            i += 1;
        }
        Some(out)
    }
}

impl Drop for MemoryBus {
    fn drop(&mut self) {
        let mut guard = self.lock();
        guard.1[self.side] = false;
        drop(guard);
        self.link.ready.notify_all();
    }
}

impl CanBus for MemoryBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        if !self.lock().1[1 - self.side] {
            return Err(BusError::Closed);
        }
        if let Some(f) = self.faulted(frame) {
            self.deliver(f);
        }
        Ok(())
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        let deadline = Instant::now() + timeout;
        let mut guard = self.lock();
        loop {
            if let Some(f) = guard.0[self.side].frames.pop_front() {
                return Ok(Some(f));
            }
            if !guard.1[1 - self.side] {
                return Err(BusError::Closed);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            guard = self
                .link
                .ready
                .wait_timeout(guard, deadline - now)
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, byte: u8) -> CanFrame {
        CanFrame::data_frame(id, &[byte, 2, 3]).expect("frame")
    }

    #[test]
    fn each_end_receives_what_the_other_sends_in_order() {
        let (mut a, mut b) = MemoryBus::pair();
        a.send(&frame(1, 10)).expect("send");
        a.send(&frame(2, 20)).expect("send");
        b.send(&frame(3, 30)).expect("send");
        assert_eq!(
            b.recv_timeout(Duration::ZERO).expect("ok"),
            Some(frame(1, 10))
        );
        assert_eq!(
            b.recv_timeout(Duration::ZERO).expect("ok"),
            Some(frame(2, 20))
        );
        assert_eq!(b.recv_timeout(Duration::ZERO).expect("ok"), None);
        assert_eq!(
            a.recv_timeout(Duration::ZERO).expect("ok"),
            Some(frame(3, 30))
        );
    }

    #[test]
    fn the_fault_plan_drops_corrupts_and_injects() {
        let (mut a, mut b) = MemoryBus::pair();
        a.drop_next(1, 2);
        a.corrupt_dlc_next(2, 1);
        for _ in 0..3 {
            a.send(&frame(1, 0)).expect("send");
        }
        a.send(&frame(2, 7)).expect("send");
        a.inject_error_frame(error_class::BUS_OFF);
        assert_eq!(a.dropped(), 2);
        assert_eq!(
            b.recv_timeout(Duration::ZERO).expect("ok"),
            Some(frame(1, 0))
        );
        let short = b.recv_timeout(Duration::ZERO).expect("ok").expect("frame");
        assert_eq!(
            (short.id, short.dlc, short.data),
            (2, 1, [7, 0, 0, 0, 0, 0, 0, 0])
        );
        let err = b.recv_timeout(Duration::ZERO).expect("ok").expect("frame");
        assert_eq!((err.kind, err.id), (FrameKind::Error, error_class::BUS_OFF));
    }

    #[test]
    fn a_dropped_end_closes_the_bus_for_the_other() {
        let (a, mut b) = MemoryBus::pair();
        drop(a);
        assert!(matches!(
            b.recv_timeout(Duration::ZERO),
            Err(BusError::Closed)
        ));
        assert!(matches!(b.send(&frame(1, 0)), Err(BusError::Closed)));
    }

    #[test]
    fn kernel_frames_convert_with_their_flags() {
        // SAFETY: can_frame is plain old data; all zeroes is a valid value.
        let mut raw: libc::can_frame = unsafe { std::mem::zeroed() };
        raw.can_id = 0x1234_5678 | libc::CAN_EFF_FLAG;
        raw.can_dlc = 3;
        raw.data[..3].copy_from_slice(&[1, 2, 3]);
        let f = from_raw(&raw);
        assert_eq!(
            (f.id, f.extended, f.kind, f.payload()),
            (0x1234_5678, true, FrameKind::Data, &[1u8, 2, 3][..])
        );
        raw.can_id = 0x181 | libc::CAN_RTR_FLAG;
        let f = from_raw(&raw);
        assert_eq!(
            (f.id, f.extended, f.kind),
            (0x181, false, FrameKind::Remote)
        );
        raw.can_id = libc::CAN_ERR_FLAG | libc::CAN_ERR_BUSOFF;
        let f = from_raw(&raw);
        assert_eq!((f.id, f.kind), (error_class::BUS_OFF, FrameKind::Error));
        // A claimed length beyond 8 is clamped, never read past the array.
        raw.can_id = 0x80;
        raw.can_dlc = 15;
        assert_eq!(from_raw(&raw).dlc, 8);
    }

    #[test]
    fn frames_convert_to_socketcan_frames_with_the_same_identity() {
        use socketcan::{EmbeddedFrame, Frame};
        let data = CanFrame::data_frame(0x203, &[9, 8, 7]).expect("frame");
        let f = to_socketcan(&data).expect("data frame");
        assert_eq!(
            (f.raw_id(), f.data(), f.is_extended()),
            (0x203, &[9u8, 8, 7][..], false)
        );
        let ext = CanFrame::with_dlc(0x0C00_0001, true, 1, [5, 0, 0, 0, 0, 0, 0, 0]);
        assert!(to_socketcan(&ext).expect("extended").is_extended());
        let err =
            to_socketcan(&CanFrame::error(error_class::PROTOCOL, [0; 8])).expect("error frame");
        assert!(err.is_error_frame());
        let too_big = CanFrame::with_dlc(0x800, false, 0, [0; 8]);
        assert!(matches!(to_socketcan(&too_big), Err(BusError::Frame(_))));
    }

    #[test]
    fn opening_an_interface_that_is_not_there_is_an_error_naming_it() {
        let err = SocketCanBus::open("nocan7").expect_err("no such interface here");
        assert!(err.to_string().contains("nocan7"), "{err}");
    }

    #[test]
    fn a_receiver_in_another_thread_wakes_on_a_frame() {
        let (mut a, mut b) = MemoryBus::pair();
        let t = std::thread::spawn(move || b.recv_timeout(Duration::from_secs(30)));
        a.send(&frame(5, 1)).expect("send");
        let got = t.join().expect("thread").expect("ok");
        assert_eq!(got, Some(frame(5, 1)));
    }
}
