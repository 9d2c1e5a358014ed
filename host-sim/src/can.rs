//! The Linux side of the bus: a SocketCAN interface as a [`seam::Bus`], with errors that say how
//! to fix them, and the two simulator-only frames of lockstep mode.
//!
//! Lockstep (deterministic on a slow or emulated machine): after putting period k's feedback on
//! the bus the emulated drives send `Sim_Sync` (id 0x7FE, u32 k); the controller runs period k on
//! it and answers `Sim_Ack` (0x7FF, u32 k) after its commands; the drives advance the physics by
//! one period once the ack has arrived. `Sim_Sync` with k = 0xFFFFFFFF ends the run. The ids are
//! node 63's command ids 0x1E and 0x1F, unused by CAN Simple, and the DBC documents them.

use std::fmt;
use std::path::Path;
use std::time::Duration as StdDuration;

use canproto::RawFrame;
use rustix::io::Errno;
use seam::{Bus, BusError, CanBus};
use socketcan::{CanSocket, Socket};

/// Id of the lockstep sync frame (drives -> controller).
pub const SIM_SYNC_ID: u16 = 0x7FE;
/// Id of the lockstep acknowledgement (controller -> drives).
pub const SIM_ACK_ID: u16 = 0x7FF;
/// Period index of the final sync: the run is over.
pub const SIM_DONE: u32 = u32::MAX;

/// A lockstep frame, if `f` is one: (is_sync, period index).
pub fn lockstep(f: &RawFrame) -> Option<(bool, u32)> {
    let k = u32::from_le_bytes(f.data().try_into().ok()?);
    match f.id() {
        SIM_SYNC_ID => Some((true, k)),
        SIM_ACK_ID => Some((false, k)),
        _ => None,
    }
}

/// The sync (`sync = true`) or ack frame of period `k`.
pub fn lockstep_frame(sync: bool, k: u32) -> RawFrame {
    let id = if sync { SIM_SYNC_ID } else { SIM_ACK_ID };
    RawFrame::new(id, &k.to_le_bytes()).unwrap_or_else(|| unreachable!("4 bytes, 11-bit id"))
}

/// Why an interface cannot be used.
#[derive(Debug)]
pub enum CanOpenError {
    /// The kernel has no SocketCAN.
    NoCanSupport(std::io::Error),
    /// No such interface.
    NoSuchInterface(String),
    /// The interface exists but is down.
    Down(String),
    /// Any other error.
    Io(String, std::io::Error),
}

impl fmt::Display for CanOpenError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoCanSupport(e) => write!(
                f,
                "this kernel has no SocketCAN ({e}); run where CAN is available, e.g. inside `bash scripts/vcan-vm.sh -- ...`"
            ),
            Self::NoSuchInterface(i) => write!(
                f,
                "CAN interface {i} does not exist; create it with: ip link add dev {i} type vcan && ip link set up {i}"
            ),
            Self::Down(i) => write!(
                f,
                "CAN interface {i} is down; bring it up with: ip link set up {i}"
            ),
            Self::Io(i, e) => write!(f, "CAN interface {i}: {e}"),
        }
    }
}

impl std::error::Error for CanOpenError {}

/// A SocketCAN interface as the cycle's bus (non-blocking), with a blocking read for lockstep.
#[derive(Debug)]
pub struct SocketBus {
    inner: CanBus<CanSocket>,
}

impl SocketBus {
    /// Opens `iface` after checking that it exists and is up.
    ///
    /// # Errors
    /// [`CanOpenError`] saying what is missing and how to create it.
    pub fn open(iface: &str) -> Result<Self, CanOpenError> {
        let sys = Path::new("/sys/class/net").join(iface);
        if !sys.exists() {
            return Err(CanOpenError::NoSuchInterface(iface.to_string()));
        }
        // IFF_UP is bit 0 of the interface flags.
        let flags = std::fs::read_to_string(sys.join("flags")).unwrap_or_default();
        let up = u32::from_str_radix(flags.trim().trim_start_matches("0x"), 16)
            .is_ok_and(|f| f & 1 == 1);
        if !up {
            return Err(CanOpenError::Down(iface.to_string()));
        }
        let sock = CanSocket::open(iface).map_err(|e| match e.raw_os_error() {
            Some(c) if c == Errno::AFNOSUPPORT.raw_os_error() => CanOpenError::NoCanSupport(e),
            Some(c) if c == Errno::PROTONOSUPPORT.raw_os_error() => CanOpenError::NoCanSupport(e),
            Some(c) if c == Errno::NODEV.raw_os_error() => {
                CanOpenError::NoSuchInterface(iface.to_string())
            }
            _ => CanOpenError::Io(iface.to_string(), e),
        })?;
        sock.set_nonblocking(true)
            .map_err(|e| CanOpenError::Io(iface.to_string(), e))?;
        Ok(Self {
            inner: CanBus::new(sock),
        })
    }

    /// Waits up to `timeout` for a frame (lockstep), with socketcan's timeout read; extended,
    /// remote and error frames are skipped (and counted) like the non-blocking path skips them.
    pub fn recv_timeout(&mut self, timeout: StdDuration) -> Option<RawFrame> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(f) = self.inner.try_recv() {
                return Some(f);
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return None;
            }
            match self.inner.can.read_frame_timeout(left) {
                Ok(f) => match RawFrame::from_frame(&f) {
                    Some(r) => return Some(r),
                    None => self.inner.skipped = self.inner.skipped.wrapping_add(1),
                },
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => return None,
                // A frame another reader took between the poll and the read: wait again.
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => {
                    self.inner.rx_errors = self.inner.rx_errors.wrapping_add(1);
                    std::thread::sleep(StdDuration::from_millis(1));
                }
            }
        }
    }

    /// Whether the socket receives its own frames once they were sent on the bus
    /// (CAN_RAW_RECV_OWN_MSGS; off by default).
    ///
    /// # Errors
    /// The socket option could not be set.
    pub fn receive_own_frames(&mut self, on: bool) -> std::io::Result<()> {
        use socketcan::SocketOptions;
        self.inner.can.set_recv_own_msgs(on)
    }

    /// Receive errors seen (error frames, overruns).
    pub fn rx_errors(&self) -> u32 {
        self.inner.rx_errors
    }
}

impl Bus for SocketBus {
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.inner.try_recv()
    }

    fn try_send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        self.inner.try_send(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_frames_round_trip_and_are_not_can_simple() {
        let f = lockstep_frame(true, 42);
        assert_eq!(lockstep(&f), Some((true, 42)));
        assert_eq!(
            lockstep(&lockstep_frame(false, SIM_DONE)),
            Some((false, SIM_DONE))
        );
        assert!(
            canproto::Message::parse(&f).is_err(),
            "the cycle never mistakes it for a drive frame"
        );
        assert_eq!(lockstep(&RawFrame::new(0x7FE, &[1, 2]).unwrap()), None);
    }

    #[test]
    fn a_missing_interface_says_how_to_create_it() {
        let e = SocketBus::open("vcan-nonexistent").unwrap_err();
        assert_eq!(
            e.to_string(),
            "CAN interface vcan-nonexistent does not exist; create it with: ip link add dev vcan-nonexistent type vcan && ip link set up vcan-nonexistent"
        );
    }
}
