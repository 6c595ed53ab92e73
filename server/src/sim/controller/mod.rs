//! The simulated DENSO controller: a b-CAP server built on the same codec as
//! the client, so any b-CAP client (ours, DENSO's Python or C client) can be
//! pointed at it.
//!
//! - [`state`]: the pure state machine ([`SimController`]): handles, arm
//!   ownership, motor, speeds, timed motion; the caller passes the time.
//! - [`server`]: the thin accept loop ([`SimRobot`]) with keep-alives, busy
//!   replies, fault injection ([`Fault`]) and the in-process observers
//!   (`current_pose`, `pose_watch`) the simulated tablet uses.

pub mod server;
pub mod state;

pub use server::{
    Fault, IDLE_TIMEOUT, MAX_CONNECTIONS, MAX_PER_PEER, SimEvent, SimEventKind, SimRobot,
};
pub use state::{SimConfig, SimController};
