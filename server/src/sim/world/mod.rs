//! The running simulated cell: one ground truth ([`Cell`]) and one seeded set of
//! error sources ([`NoiseConfig`]) behind the same interfaces a real cell has.
//!
//! - the arm: [`SimRobot`] (a b-CAP server on a loopback port) and a
//!   [`BcapRobot`] connected to it over TCP, so every motion goes through b-CAP;
//!   the flange really is where the controller says plus the smooth positioning
//!   error and a per-move settling offset ([`PhysicalArm`]);
//! - the tablet: a task that watches the arm (`SimRobot::pose_watch`) and, when
//!   the pen tip reaches the screen plane, reports one contact at the tip's CSS
//!   position through the real page protocol ([`SimTablet`] on the daemon's
//!   WebSocket); it re-arms when the tip lifts; while the tip is above the page
//!   within [`WorldConfig::hover_range_mm`] it reports the pen's hover, as an
//!   active pen's digitiser does, and once more when it leaves that range;
//! - the camera ([`WorldCamera`]): renders what the hand camera sees from the
//!   arm's *current* pose, so a capture away from the capture pose looks wrong,
//!   as it would on a real cell, with the landmarks the simulated tablet's
//!   screen draws during each frame's exposure, at the camera's frame rate;
//! - the operator ([`crate::sim::operator::SimJogger`]), built on the above;
//! - the cell as it is *now* ([`Truth`]): the configured cell until a test
//!   changes it on purpose ([`SimWorld::change_pen`] after a tool change,
//!   [`SimWorld::move_tablet`] for a knocked tablet); the tablet, the camera
//!   and the operator all read it, so the change is seen the way a real one is.
//!
//! Owns tasks and sockets; the geometry and the error models are pure
//! ([`crate::sim::cell`], [`crate::sim::noise`]).

use std::sync::{Arc, Mutex, MutexGuard, PoisonError, RwLock};
use std::time::{Duration, Instant, SystemTime};

use protocol::bcap::message::fid;
use protocol::tablet::{Ack, Hello, Size};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::camera::{Scene, SimCameraConfig};
use super::cell::Cell;
use super::controller::{SimConfig, SimRobot};
use super::noise::{self, NoiseConfig, PositioningError, gaussian, settling_offset};
use super::tablet::{SimScreen, SimTablet, SimTabletError};
use crate::camera::{CameraError, Frame, FrameSource};
use crate::geometry::DensoPose;
use crate::robot::{BcapConfig, BcapRobot, Robot, RobotError, Workspace};

mod digitiser;
use digitiser::PenWatcher;

/// A contact re-arms once the tip is this far above the screen, mm (a real
/// digitiser has hysteresis too: hover is not contact).
pub const REARM_HEIGHT_MM: f64 = 0.5;

/// The simulated digitiser's hover range by default, mm.
pub const DEFAULT_HOVER_RANGE_MM: f64 = 10.0;

/// The shortest interval between two hover reports of a pen that stays in
/// range, s (the page reports once per animation frame: 60 Hz).
const HOVER_PERIOD_S: f64 = 1.0 / 60.0;

/// How the simulated cell is built.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldConfig {
    /// The ground truth.
    pub cell: Cell,
    /// The error sources.
    pub noise: NoiseConfig,
    /// The renderer's look (light, blur, landmark size); its noise fields are
    /// replaced by `noise`'s.
    pub camera: SimCameraConfig,
    /// The arm's linear speed at 100 %, mm/s (and deg/s for orientation).
    pub max_speed_mm_s: f64,
    /// The page's size, CSS px (a Surface Pro 7 at 200 %: 1368 × 912): contacts
    /// outside it are not on the screen.
    pub page_size_css: [f64; 2],
    /// How far above the glass the digitiser sees the pen hover, mm (an
    /// active pen's range: about 10 mm; 0: a passive stylus, never reported
    /// before it touches).
    pub hover_range_mm: f64,
}

impl WorldConfig {
    /// `cell` with the default noise, a Surface Pro 7-sized page and a
    /// 250 mm/s arm.
    pub fn new(cell: Cell) -> Self {
        Self {
            cell,
            noise: NoiseConfig::default(),
            camera: SimCameraConfig::default(),
            max_speed_mm_s: 250.0,
            page_size_css: [1368.0, 912.0],
            hover_range_mm: DEFAULT_HOVER_RANGE_MM,
        }
    }

    /// The renderer settings with this world's camera noise.
    fn render_config(&self) -> SimCameraConfig {
        SimCameraConfig {
            seed: self.noise.stream_seed(noise::stream::CAMERA),
            noise_sigma: self.noise.sensor_noise_grey,
            depth_noise_mm: self.noise.depth_noise_mm,
            depth_dropout: self.noise.depth_dropout,
            page_size_css: self.page_size_css,
            ..self.camera.clone()
        }
    }
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self::new(Cell::paper())
    }
}

/// Why the simulated cell could not start or attach.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The configuration is unusable.
    #[error("simulated cell: {0}")]
    Config(String),
    /// The loopback b-CAP port could not be bound.
    #[error("simulated controller: cannot listen on loopback: {0}")]
    Listen(#[from] std::io::Error),
    /// The b-CAP client could not connect or prepare the arm.
    #[error("simulated controller: {0}")]
    Robot(#[from] RobotError),
    /// The simulated tablet could not join the daemon.
    #[error("simulated tablet: {0}")]
    Tablet(#[from] SimTabletError),
}

/// The flange as it really is: the controller's pose plus the positioning error
/// and the current move's settling offset.
#[derive(Debug)]
pub struct PhysicalArm {
    controller: SimRobot,
    field: PositioningError,
    repeatability_mm: f64,
    seed: u64,
    state: Mutex<ArmState>,
}

#[derive(Debug)]
struct ArmState {
    offset: [f64; 3],
    /// The Robot_Move count the offset belongs to.
    move_no: u64,
}

impl PhysicalArm {
    fn new(controller: SimRobot, noise: &NoiseConfig) -> Self {
        Self {
            controller,
            field: PositioningError::new(noise),
            repeatability_mm: noise.repeatability_mm,
            seed: noise.stream_seed(noise::stream::REPEATABILITY),
            state: Mutex::new(ArmState {
                offset: [0.0; 3],
                move_no: 0,
            }),
        }
    }

    fn lock(&self) -> MutexGuard<'_, ArmState> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The real flange pose for a pose the controller reported. Each move
    /// settles with its own offset, drawn from the seed and the move's number,
    /// so a run is reproducible whatever the timing.
    pub fn physical(&self, reported: &DensoPose) -> DensoPose {
        let move_no = self.controller.requests_received(fid::ROBOT_MOVE);
        let offset = {
            let mut s = self.lock();
            if move_no != s.move_no {
                let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ move_no);
                s.offset = settling_offset(&mut rng, self.repeatability_mm);
                s.move_no = move_no;
            }
            s.offset
        };
        self.field.physical(reported, offset)
    }

    /// The real flange pose now.
    pub fn pose(&self) -> DensoPose {
        self.physical(&self.controller.current_pose())
    }

    /// The pose to command so that the flange really reaches `wanted` (what an
    /// operator does by eye; the settling offset stays).
    pub fn command_for(&self, wanted: &DensoPose) -> DensoPose {
        self.field.command_for(wanted)
    }
}

/// The cell as it is now, shared by the simulated tablet, camera and operator.
/// It starts as the configured cell; only the test knobs of [`SimWorld`]
/// change it (a calibration is judged against the cell it was made on, so a
/// change is a fault the drift check and the pen re-calibration must find).
#[derive(Debug, Clone)]
pub struct Truth(Arc<RwLock<Cell>>);

impl Truth {
    /// The truth `cell`, unchanged so far.
    pub fn new(cell: Cell) -> Self {
        Self(Arc::new(RwLock::new(cell)))
    }

    /// Computes with the cell as it is now (a read lock, no clone).
    pub fn with<T>(&self, f: impl FnOnce(&Cell) -> T) -> T {
        f(&self.0.read().unwrap_or_else(PoisonError::into_inner))
    }

    /// A copy of the cell as it is now.
    pub fn get(&self) -> Cell {
        self.with(Cell::clone)
    }

    /// Changes the cell (plain data: a panic elsewhere leaves it usable).
    pub fn modify(&self, f: impl FnOnce(&mut Cell)) {
        f(&mut self.0.write().unwrap_or_else(PoisonError::into_inner));
    }
}

/// The latest pen contact the simulated tablet reported.
#[derive(Debug, Clone, PartialEq)]
pub struct PenContact {
    /// Contacts reported so far (0: none yet).
    pub count: u64,
    /// Where, CSS px.
    pub x: f64,
    /// Where, CSS px.
    pub y: f64,
    /// The daemon's ack (with Δ when a landmark is active), or why it refused.
    pub ack: Result<Ack, String>,
}

/// A running simulated cell. Dropping it does not stop it; cancel the shutdown
/// token given to [`SimWorld::start`] (or call [`SimWorld::shutdown`]).
#[derive(Debug)]
pub struct SimWorld {
    config: WorldConfig,
    /// The cell as it is now (the operator jogs by it).
    pub(super) truth: Truth,
    controller: SimRobot,
    robot: BcapRobot,
    arm: Arc<PhysicalArm>,
    contacts_tx: Arc<watch::Sender<PenContact>>,
    contacts: watch::Receiver<PenContact>,
    screen: SimScreen,
    shutdown: CancellationToken,
    tablet_stop: CancellationToken,
    tracker: TaskTracker,
}

impl SimWorld {
    /// Starts the simulated controller on `127.0.0.1:0`, connects a b-CAP
    /// client to it, takes the arm and switches the motor on (what the operator
    /// does on the teach pendant before a session). The arm starts at the
    /// cell's capture pose.
    ///
    /// # Errors
    /// [`WorldError`] naming the part that failed.
    pub async fn start(
        config: WorldConfig,
        shutdown: CancellationToken,
    ) -> Result<Self, WorldError> {
        config.noise.validate().map_err(WorldError::Config)?;
        if !(config.hover_range_mm.is_finite() && config.hover_range_mm >= 0.0) {
            return Err(WorldError::Config(format!(
                "the hover range must be 0 mm or more, not {} mm",
                config.hover_range_mm
            )));
        }
        if !(config.max_speed_mm_s.is_finite() && config.max_speed_mm_s > 0.0) {
            return Err(WorldError::Config(format!(
                "the arm's speed must be positive, not {} mm/s",
                config.max_speed_mm_s
            )));
        }
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let sim_config = SimConfig {
            initial_pose: config.cell.capture_pose,
            max_speed_mm_s: config.max_speed_mm_s,
            ..SimConfig::default()
        };
        let controller = SimRobot::start(listener, sim_config, shutdown.child_token())?;
        let robot =
            BcapRobot::connect(BcapConfig::new(controller.local_addr().to_string())).await?;
        robot.take_arm().await?;
        robot.set_motor(true).await?;
        let arm = Arc::new(PhysicalArm::new(controller.clone(), &config.noise));
        let (contacts_tx, contacts) = watch::channel(PenContact {
            count: 0,
            x: f64::NAN,
            y: f64::NAN,
            ack: Err("no contact yet".into()),
        });
        Ok(Self {
            truth: Truth::new(config.cell.clone()),
            config,
            controller,
            robot,
            arm,
            contacts_tx: Arc::new(contacts_tx),
            contacts,
            screen: SimScreen::new(),
            tablet_stop: shutdown.child_token(),
            shutdown,
            tracker: TaskTracker::new(),
        })
    }

    /// The ground truth as configured (before any [`SimWorld::change_pen`]
    /// or [`SimWorld::move_tablet`]).
    pub fn cell(&self) -> &Cell {
        &self.config.cell
    }

    /// The ground truth as it is now.
    pub fn truth(&self) -> Cell {
        self.truth.get()
    }

    /// Test knob, a tool change: the pen tip is now at `pen_tip` in the hand
    /// frame (mm). The tablet reports contacts of the new tip from the next
    /// pose on, and the simulated operator jogs with it (they look at the pen).
    pub fn change_pen(&self, pen_tip: [f64; 3]) {
        self.truth.modify(|c| c.pen_tip = pen_tip);
    }

    /// Test knob, a knocked tablet: the tablet moves by (`dx_mm`, `dy_mm`) in
    /// the base frame, without turning. The page keeps its landmarks, so the
    /// camera sees them shifted and a touch at the old targets misses them.
    pub fn move_tablet(&self, dx_mm: f64, dy_mm: f64) {
        self.truth.modify(|c| {
            c.base_to_tablet.x += dx_mm;
            c.base_to_tablet.y += dy_mm;
        });
    }

    /// The configuration.
    pub fn config(&self) -> &WorldConfig {
        &self.config
    }

    /// The simulated controller (observers, fault injection).
    pub fn controller(&self) -> &SimRobot {
        &self.controller
    }

    /// The b-CAP client connected to the simulated controller.
    pub fn robot(&self) -> BcapRobot {
        self.robot.clone()
    }

    /// The flange as it really is.
    pub fn arm(&self) -> Arc<PhysicalArm> {
        self.arm.clone()
    }

    /// A box around the tablet, from the page's corners up to 300 mm above it,
    /// grown by 60 mm sideways: where calibration and check moves may go.
    pub fn workspace(&self) -> Workspace {
        let cell = &self.config.cell;
        let [w, h] = self.config.page_size_css;
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for (x, y) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
            let p = cell.page_to_base(x, y);
            for (i, v) in [p.x, p.y, p.z].into_iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        let capture = cell.capture_pose;
        Workspace {
            min: [min[0] - 60.0, min[1] - 60.0, min[2]],
            max: [
                max[0] + 60.0,
                max[1] + 60.0,
                (max[2] + 300.0).max(capture.z + 50.0),
            ],
        }
    }

    /// The simulated camera: renders from the arm's current real pose what
    /// the simulated tablet's screen shows.
    pub fn camera(&self) -> WorldCamera {
        WorldCamera {
            arm: self.arm.clone(),
            truth: self.truth.clone(),
            screen: self.screen.clone(),
            render: self.config.render_config(),
            noise: self.config.noise.clone(),
            captures: 0,
            scenes: 0,
            scene: None,
            next_frame: None,
        }
    }

    /// The simulated tablet's screen (what the camera sees it draw).
    pub fn screen(&self) -> SimScreen {
        self.screen.clone()
    }

    /// The simulated tablet's contacts (the latest; `count` goes up by one per
    /// contact).
    pub fn contacts(&self) -> watch::Receiver<PenContact> {
        self.contacts.clone()
    }

    /// The hello the simulated tablet sends: the page size, devicePixelRatio
    /// from the cell's screen.
    pub fn tablet_hello(&self) -> Hello {
        let mut hello = SimTablet::surface_pro_7_hello();
        let [w, h] = self.config.page_size_css;
        hello.device_pixel_ratio = self.config.cell.screen.device_pixel_ratio;
        hello.viewport = Size {
            width: w,
            height: h,
        };
        hello.screen = hello.viewport;
        hello
    }

    /// Connects the simulated tablet to the daemon's tablet WebSocket
    /// (`ws://host:port/ws/tablet[?token=…]`) and starts watching the pen.
    ///
    /// # Errors
    /// [`WorldError::Tablet`] when the daemon does not welcome it.
    pub async fn attach_tablet(&self, ws_url: &str) -> Result<(), WorldError> {
        let tablet =
            SimTablet::connect_to_screen(ws_url, self.tablet_hello(), self.screen.clone()).await?;
        let watcher = PenWatcher {
            truth: self.truth.clone(),
            page: self.config.page_size_css,
            hover_range_mm: self.config.hover_range_mm,
            arm: self.arm.clone(),
            poses: self.controller.pose_watch(),
            contacts: self.contacts_tx.clone(),
        };
        self.tracker
            .spawn(watcher.run(tablet, self.tablet_stop.child_token()));
        Ok(())
    }

    /// Test knob, a lost tablet: the simulated tablet closes its connection
    /// to the daemon and stops reporting contacts (the rest keeps running).
    pub fn detach_tablet(&self) {
        self.tablet_stop.cancel();
    }

    /// Stops the client (it releases its b-CAP session while the controller
    /// still listens), the tablet and the controller, and waits for them.
    pub async fn shutdown(&self) {
        self.robot.shutdown().await;
        self.shutdown.cancel();
        self.tracker.close();
        self.tracker.wait().await;
        self.controller.shutdown().await;
    }
}

/// The simulated hand camera of a [`SimWorld`]: each capture waits for the
/// camera's next frame (its frame rate), renders the cell from the flange's
/// real pose with the landmarks the tablet's screen drew during the frame's
/// exposure, with the next seed of the camera stream, and applies the lens's
/// systematic errors. The scene is rendered once per pose: while the arm
/// stands still only the page and the noise change, as on a real cell; the
/// blob jitter is drawn with each new scene.
#[derive(Debug)]
pub struct WorldCamera {
    arm: Arc<PhysicalArm>,
    truth: Truth,
    screen: SimScreen,
    render: SimCameraConfig,
    noise: NoiseConfig,
    captures: u64,
    scenes: u64,
    scene: Option<CachedScene>,
    next_frame: Option<Instant>,
}

/// A scene and what it was rendered from.
#[derive(Debug)]
struct CachedScene {
    hand: DensoPose,
    cell: Cell,
    ids: Vec<u32>,
    scene: Scene,
}

impl WorldCamera {
    /// Renders one frame with the hand at `hand` and capture number `n`, the
    /// landmarks drawn for `drawn` of the exposure (layout order; `None`: all
    /// of them), stamped now.
    pub fn render_at(&mut self, hand: &DensoPose, n: u64, drawn: Option<&[f32]>) -> Frame {
        let seed = self.render.seed.wrapping_add(n);
        let cached = self.scene_at(hand);
        let all;
        let drawn = match drawn {
            Some(d) => d,
            None => {
                all = cached.scene.all_drawn();
                &all
            }
        };
        let mut frame = cached.scene.frame(drawn, seed);
        noise::distort_frame(&mut frame, &self.noise);
        frame.captured_at = SystemTime::now();
        frame
    }

    /// The scene at `hand` with the cell as it is now, rendered if the arm or
    /// the cell changed since the last one.
    fn scene_at(&mut self, hand: &DensoPose) -> &CachedScene {
        let cell = self.truth.get();
        let fresh = self
            .scene
            .as_ref()
            .is_none_or(|c| c.hand != *hand || c.cell != cell);
        if fresh {
            let mut view = cell.clone();
            view.capture_pose = *hand;
            let mut rng = ChaCha8Rng::seed_from_u64(self.render.seed ^ 0xB10B ^ self.scenes);
            self.scenes += 1;
            let jitter: Vec<(f64, f64)> = view
                .layout
                .landmarks
                .iter()
                .map(|_| {
                    let du = self.noise.blob_jitter_px * gaussian(&mut rng);
                    let dv = self.noise.blob_jitter_px * gaussian(&mut rng);
                    (du, dv)
                })
                .collect();
            let scene = Scene::new(&view, &self.render, &jitter);
            self.scene = Some(CachedScene {
                hand: *hand,
                ids: view.layout.landmarks.iter().map(|l| l.id).collect(),
                cell,
                scene,
            });
        }
        self.scene.as_ref().expect("a scene was just rendered")
    }

    /// Waits for the end of the camera's next frame; returns its exposure
    /// (start, end). Frames come at the frame rate whether or not anyone
    /// asks: a request between two frames gets the next one.
    fn next_exposure(&mut self) -> (Instant, Instant) {
        let now = Instant::now();
        let exposure = Duration::from_secs_f64(self.render.exposure_ms.max(0.0) / 1000.0);
        if !(self.render.frame_rate_hz.is_finite() && self.render.frame_rate_hz > 0.0) {
            return (now.checked_sub(exposure).unwrap_or(now), now);
        }
        let period = Duration::from_secs_f64(1.0 / self.render.frame_rate_hz);
        let mut due = self.next_frame.unwrap_or(now);
        if due < now {
            let behind = now.duration_since(due).as_secs_f64();
            let frames = (behind / period.as_secs_f64()).ceil() as u32;
            due += period * frames;
        }
        if due > now {
            std::thread::sleep(due - now);
        }
        self.next_frame = Some(due + period);
        (due.checked_sub(exposure).unwrap_or(due), due)
    }
}

impl FrameSource for WorldCamera {
    fn describe(&self) -> String {
        format!(
            "simulated {}×{} RGB-D camera on the simulated arm",
            self.truth.with(|c| c.intrinsics.width),
            self.truth.with(|c| c.intrinsics.height)
        )
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        let (start, end) = self.next_exposure();
        let hand = self.arm.pose();
        let n = self.captures;
        self.captures += 1;
        let ids = self.scene_at(&hand).ids.clone();
        let drawn = self.screen.drawn_during(&ids, start, end);
        let mut frame = self.render_at(&hand, n, Some(&drawn));
        // Stamped with the end of its exposure, as a camera stamps its frames.
        frame.captured_at = SystemTime::now()
            .checked_sub(Instant::now().saturating_duration_since(end))
            .unwrap_or(frame.captured_at);
        Ok(frame)
    }
}
