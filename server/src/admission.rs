//! Who gets a connection: the admission rule of every listener (the daemon's
//! HTTP in [`crate::http::listener`], the simulated controller's b-CAP in
//! [`crate::sim::controller`]).
//!
//! Caps that never make anyone wait: at most `per_peer` connections per peer
//! address and `total` in all. A newcomer is admitted at once; when it would
//! pass a cap, the longest-idle connection (no request in flight, not
//! pinned) of that peer, or for the total of any peer, is told to close
//! ([`Slot::evicted`]) to make room. Sockets held open and silent therefore
//! cannot lock anyone out: each new connection takes the place of
//! the stalest idle one. Only when every candidate is busy or pinned (a
//! WebSocket; a b-CAP session holding the arm) is the newcomer refused.
//!
//! No I/O: the listeners own the sockets and close an evicted one.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio_util::sync::CancellationToken;

/// The connections admitted now; decides who gets in. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Admission {
    total: usize,
    per_peer: usize,
    epoch: Instant,
    inner: Arc<Mutex<Registry>>,
}

#[derive(Debug, Default)]
struct Registry {
    next_id: u64,
    conns: HashMap<u64, Arc<Conn>>,
}

/// One admitted connection, as admission sees it.
#[derive(Debug)]
struct Conn {
    peer: IpAddr,
    epoch: Instant,
    /// Requests being handled now.
    in_flight: AtomicUsize,
    /// Milliseconds since `epoch` when it last became idle (or was admitted).
    idle_since_ms: AtomicU64,
    /// Never closed to make room (a WebSocket, a session holding the arm).
    pinned: AtomicBool,
    /// Cancelled when it must close to make room.
    evict: CancellationToken,
}

impl Conn {
    fn now_ms(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX)
    }

    /// Idle since (ms), or `None` while it is busy or pinned.
    fn idle_since(&self) -> Option<u64> {
        let idle =
            self.in_flight.load(Ordering::Acquire) == 0 && !self.pinned.load(Ordering::Acquire);
        idle.then(|| self.idle_since_ms.load(Ordering::Acquire))
    }
}

impl Admission {
    /// At most `total` connections, `per_peer` from one address (each at
    /// least 1).
    pub fn new(total: usize, per_peer: usize) -> Self {
        Self {
            total: total.max(1),
            per_peer: per_peer.max(1),
            epoch: Instant::now(),
            inner: Arc::default(),
        }
    }

    /// A slot for a new connection from `peer`, telling the longest-idle
    /// connection to close if a cap is reached; `None` if every candidate is
    /// busy or pinned.
    pub fn admit(&self, peer: IpAddr) -> Option<Slot> {
        let mut reg = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let of_peer = reg.conns.values().filter(|c| c.peer == peer).count();
        let victim = if of_peer >= self.per_peer {
            Some(reg.longest_idle(|c| c.peer == peer)?)
        } else if reg.conns.len() >= self.total {
            Some(reg.longest_idle(|_| true)?)
        } else {
            None
        };
        if let Some(id) = victim
            && let Some(old) = reg.conns.remove(&id)
        {
            old.evict.cancel();
        }
        let id = reg.next_id;
        reg.next_id += 1;
        let conn = Arc::new(Conn {
            peer,
            epoch: self.epoch,
            in_flight: AtomicUsize::new(0),
            idle_since_ms: AtomicU64::new(0),
            pinned: AtomicBool::new(false),
            evict: CancellationToken::new(),
        });
        conn.idle_since_ms.store(conn.now_ms(), Ordering::Release);
        reg.conns.insert(id, conn.clone());
        Some(Slot {
            id,
            conn,
            registry: self.inner.clone(),
        })
    }

    /// Connections admitted and not yet closed.
    pub fn len(&self) -> usize {
        self.inner
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .conns
            .len()
    }

    /// True when no connection is admitted.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Registry {
    fn longest_idle(&self, of: impl Fn(&Conn) -> bool) -> Option<u64> {
        self.conns
            .iter()
            .filter(|(_, c)| of(c))
            .filter_map(|(id, c)| c.idle_since().map(|t| (t, *id)))
            .min()
            .map(|(_, id)| id)
    }
}

/// A connection's place; given back when dropped (keep it with the socket).
#[derive(Debug)]
pub struct Slot {
    id: u64,
    conn: Arc<Conn>,
    registry: Arc<Mutex<Registry>>,
}

impl Slot {
    /// A handle to mark requests on this connection (cheap to clone).
    pub fn activity(&self) -> Activity {
        Activity(self.conn.clone())
    }

    /// Cancelled when this connection must close to make room.
    pub fn evicted(&self) -> CancellationToken {
        self.conn.evict.clone()
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut reg = self.registry.lock().unwrap_or_else(|p| p.into_inner());
        reg.conns.remove(&self.id);
    }
}

/// Marks what a connection is doing, for admission.
#[derive(Debug, Clone)]
pub struct Activity(Arc<Conn>);

impl Activity {
    /// A request is in flight until the returned guard drops.
    pub fn begin_request(&self) -> Busy {
        self.0.in_flight.fetch_add(1, Ordering::AcqRel);
        Busy(self.0.clone())
    }

    /// Pins the connection (never closed to make room) or unpins it.
    pub fn set_pinned(&self, pinned: bool) {
        if !pinned {
            self.0
                .idle_since_ms
                .store(self.0.now_ms(), Ordering::Release);
        }
        self.0.pinned.store(pinned, Ordering::Release);
    }

    /// True once it has been told to close.
    pub fn is_evicted(&self) -> bool {
        self.0.evict.is_cancelled()
    }
}

/// A request in flight; marks the connection idle again when dropped
/// (answered, or its future dropped).
#[derive(Debug)]
pub struct Busy(Arc<Conn>);

impl Drop for Busy {
    fn drop(&mut self) {
        self.0
            .idle_since_ms
            .store(self.0.now_ms(), Ordering::Release);
        self.0.in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(last: u8) -> IpAddr {
        IpAddr::from([127, 0, 0, last])
    }

    #[test]
    fn a_peer_at_its_cap_gives_up_its_own_longest_idle_connection() {
        let a = Admission::new(10, 2);
        let first = a.admit(ip(2)).unwrap();
        let second = a.admit(ip(2)).unwrap();
        let other = a.admit(ip(3)).unwrap();
        // `second` is busy: only `first` may go.
        let _busy = second.activity().begin_request();
        let third = a.admit(ip(2)).unwrap();
        assert!(first.evicted().is_cancelled());
        assert!(!second.evicted().is_cancelled());
        assert!(!other.evicted().is_cancelled());
        // Both of the peer's connections busy: a newcomer is refused...
        let _busy3 = third.activity().begin_request();
        assert!(a.admit(ip(2)).is_none());
        // ...and another peer still gets in.
        assert!(a.admit(ip(4)).is_some());
    }

    #[test]
    fn at_the_total_cap_the_longest_idle_of_any_peer_goes_and_pinned_ones_stay() {
        let a = Admission::new(3, 3);
        let ws = a.admit(ip(2)).unwrap();
        ws.activity().set_pinned(true);
        let old = a.admit(ip(3)).unwrap();
        let newer = a.admit(ip(3)).unwrap();
        // `newer` became idle later than `old`.
        drop(newer.activity().begin_request());
        let _in = a.admit(ip(4)).unwrap();
        assert!(old.evicted().is_cancelled() || newer.evicted().is_cancelled());
        assert!(!ws.evicted().is_cancelled());
        assert_eq!(a.len(), 3);
        // A dropped slot is given back (an evicted one already was).
        drop(old);
        drop(newer);
        assert_eq!(a.len(), 2);
    }
}
