//! Starting a console: its background tasks, spawned on the daemon's task
//! tracker and ended by its shutdown token: one forwards the tablets' touches
//! to the consoles, one reads the live hand pose while a console watches.

use std::sync::{Arc, Weak};
use std::time::{Duration, Instant};

use tokio::sync::{broadcast, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::{Console, Event, lock};
use crate::devices::Devices;
use crate::session::SessionStore;
use crate::tablet::{TabletHub, Touch};

/// How often the live hand pose is read while a console is connected.
pub const POSE_INTERVAL: Duration = Duration::from_millis(250);

impl Console {
    /// Starts a console over `hub` and `devices`, keeping sessions in
    /// `store`: its background tasks (touch listener, live pose) and the
    /// checks it runs are spawned on `tasks` and end with `shutdown`.
    ///
    /// # Panics
    /// Outside a tokio runtime.
    pub fn start(
        hub: TabletHub,
        devices: Devices,
        store: Option<SessionStore>,
        shutdown: CancellationToken,
        tasks: TaskTracker,
    ) -> Arc<Self> {
        let console = Arc::new(Console::new(hub, devices, store, shutdown, tasks));
        console.tasks.spawn(listen_touches(
            Arc::downgrade(&console),
            console.hub.subscribe(),
            console.shutdown.clone(),
        ));
        console.tasks.spawn(publish_pose(
            Arc::downgrade(&console),
            console.consoles.subscribe(),
            console.shutdown.clone(),
        ));
        console
    }
}

async fn listen_touches(
    console: Weak<Console>,
    mut touches: broadcast::Receiver<Touch>,
    shutdown: CancellationToken,
) {
    loop {
        let touch = tokio::select! {
            () = shutdown.cancelled() => return,
            t = touches.recv() => t,
        };
        let Some(console) = console.upgrade() else {
            return;
        };
        match touch {
            Ok(touch) => {
                lock(&console.live).last_touch = Some((touch.clone(), Instant::now()));
                console.emit(Event::Touch { touch });
            }
            Err(broadcast::error::RecvError::Lagged(_)) => {}
            Err(broadcast::error::RecvError::Closed) => return,
        }
    }
}

async fn publish_pose(
    console: Weak<Console>,
    mut consoles: watch::Receiver<usize>,
    shutdown: CancellationToken,
) {
    let mut tick = tokio::time::interval(POSE_INTERVAL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            () = shutdown.cancelled() => return,
            _ = tick.tick() => {}
        }
        if *consoles.borrow_and_update() == 0 {
            // Nobody watches: wait for a console rather than poll the arm.
            tokio::select! {
                () = shutdown.cancelled() => return,
                r = consoles.changed() => if r.is_err() { return },
            }
            continue;
        }
        let Some(console) = console.upgrade() else {
            return;
        };
        if console.devices.robot.is_none() {
            continue;
        }
        let pose = console.read_pose().await.map_err(|e| e.message);
        lock(&console.live).pose = Some(pose.clone());
        let (pose, error) = match pose {
            Ok(p) => (Some(p), None),
            Err(e) => (None, Some(e)),
        };
        console.emit(Event::Pose { pose, error });
    }
}
