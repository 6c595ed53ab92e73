//! The console's HTTP face: the page at `/`, the REST API under `/api/` and
//! the event WebSocket `/ws/console`. Every route except `POST /api/stop`
//! wants the operator's token (a tablet's token gets 403): stop halts the arm,
//! and anyone who can reach the daemon may do that.
//!
//! | method | path | what |
//! |---|---|---|
//! | GET | `/` , `/console/*.js` (ES modules), `/console.css` | the console page |
//! | GET | `/api/console/status` | devices, live hand pose, active landmark, job, tablet URL token |
//! | GET | `/api/console/tablet-qr.svg` | the tablet page's URL (with its token in LAN mode) as a QR code |
//! | POST | `/api/camera-check` | one frame, the landmarks detected, the verdict in words (no session needed) |
//! | GET | `/api/camera-check/overlay.png` | the last camera check's detection drawn over its frame |
//! | GET, POST | `/api/sessions` | list; new (`{"label": …}`) |
//! | GET | `/api/sessions/{id}` | everything about a session |
//! | POST | `/api/sessions/{id}/capture` | grab, detect, save frame + overlay |
//! | GET | `/api/sessions/{id}/captures/{n}/{file}` | `colour.png`, `overlay.png`, `depth.png`, `camera.json` |
//! | POST | `/api/sessions/{id}/landmark` | `{"landmark_id": m}`: the record step's landmark |
//! | POST | `/api/sessions/{id}/record` | `{"landmark_id": m}`: hand pose + last Δ, durable |
//! | POST | `/api/sessions/{id}/jog` | `{"landmark_id": m}`: the simulated operator jogs (sim only) |
//! | POST | `/api/sessions/{id}/capture-pose` | the arm back to the current capture's pose (guarded, slow: straight up, then over) |
//! | POST | `/api/sessions/{id}/calibrate` | `{"fit": "planar"/"3d", "model": "htm"/"dh", "stage2": true, "seed": 1}` (`fit` unset: `3d` with automatic touches) |
//! | GET | `/api/sessions/{id}/calibrations/{n}` (or `latest`) | a calibration |
//! | GET | `/api/sessions/{id}/calibrations/{n}/plots/{name}.svg` | `camera-tablet`, `hand-stage1`, `hand-stage2` |
//! | GET | `/api/sessions/{id}/calibrations/{n}/quality` | its quality report: held-out error, standard errors, warnings, advice |
//! | GET | `/api/sessions/{id}/calibrations/{n}/quality/map.svg` | its predicted touching-error map |
//! | POST | `/api/sessions/{id}/pen/start` | `{"calibration": n, "session": id, "calibration_json": {…}, "touches": 3}`: a pen re-calibration's plan |
//! | POST | `/api/sessions/{id}/pen/select` | `{"step": k}`: the step's landmark and yaw become the one being recorded |
//! | POST | `/api/sessions/{id}/pen/jog` | `{"step": k}`: the simulated operator jogs there (sim only) |
//! | POST | `/api/sessions/{id}/pen/record` | `{"step": k}`: hand pose + last Δ, durable |
//! | POST | `/api/sessions/{id}/pen/fit` | fit the new pen, keep the calibration with it (and aim with it) |
//! | POST | `/api/sessions/{id}/drift` | `{"calibration": n, "touches": 3, …}`: the drift check's touches and verdict |
//! | GET | `/api/sessions/{id}/drifts/{n}` (or `latest`) | a drift check |
//! | POST | `/api/sessions/{id}/autotouch` | `{"pen_length_mm": 150, "touches": 30, "hover": true}`: the robot collects touches by itself |
//! | POST | `/api/sessions/{id}/check` | `{"calibration": n, "settings": {…}}`: start the touch-error check |
//! | GET | `/api/sessions/{id}/checks/{n}` (or `latest`) | a check's report |
//! | GET | `/api/sessions/{id}/dataset.json` | export (also written beside the captures) |
//! | GET | `/api/sessions/{id}/calibration.json` | the latest calibration (planar or 3-D), as a file |
//! | GET | `/api/sessions/{id}/calibrations/{n}/report.html` (or `latest`) | the calibration report to keep: one self-contained HTML file |
//! | POST | `/api/stop` | halt the arm at once, stop a running check |
//! | GET | `/ws/console` | [`crate::console::Event`]s as JSON text messages |
//!
//! The handlers take the [`Console`] as axum sub-state (`FromRef`), and a
//! [`ConsoleError`]'s kind becomes the status code here: the console itself
//! knows nothing of HTTP.

pub mod assets;

use std::sync::Arc;

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::extract::{FromRef, FromRequestParts, Path, State};
use axum::http::request::Parts;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use tokio::sync::broadcast::error::RecvError;

use super::auth::{Access, RequireOperator};
use super::state::AppState;
use super::target::ActiveCalibration;
use crate::console::autotouch::AutoTouchRequest;
use crate::console::drift::DriftRequest;
use crate::console::pen::{PenStartRequest, PenStepRequest};
use crate::console::{
    AnyCalibration, CalibrateRequest, CheckRequest, Console, ConsoleError, ErrorKind, Fitted,
    NewSession,
};
use crate::plots::residuals::{PlotKind, plot};

/// The console's routes (to merge into the daemon's, before `http::finish`).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/", get(assets::console_html))
        .route("/console/{file}", get(assets::console_module))
        .route("/console.css", get(assets::console_css))
        .route("/api/console/status", get(status))
        .route("/api/console/tablet-qr.svg", get(tablet_qr))
        .route("/api/camera-check", post(camera_check))
        .route("/api/camera-check/overlay.png", get(camera_check_overlay))
        .route("/api/sessions", get(list_sessions).post(new_session))
        .route("/api/sessions/{id}", get(view))
        .route("/api/sessions/{id}/capture", post(capture))
        .route("/api/sessions/{id}/captures/{n}/{file}", get(capture_file))
        .route("/api/sessions/{id}/landmark", post(select_landmark))
        .route("/api/sessions/{id}/record", post(record))
        .route("/api/sessions/{id}/jog", post(jog))
        .route("/api/sessions/{id}/capture-pose", post(capture_pose))
        .route("/api/sessions/{id}/calibrate", post(calibrate))
        .route("/api/sessions/{id}/calibrations/{n}", get(calibration))
        .route(
            "/api/sessions/{id}/calibrations/{n}/plots/{name}",
            get(calibration_plot),
        )
        .route(
            "/api/sessions/{id}/calibrations/{n}/quality",
            get(calibration_quality),
        )
        .route(
            "/api/sessions/{id}/calibrations/{n}/quality/map.svg",
            get(calibration_quality_map),
        )
        .route(
            "/api/sessions/{id}/calibrations/{n}/report.html",
            get(calibration_report),
        )
        .route("/api/sessions/{id}/pen/start", post(pen_start))
        .route("/api/sessions/{id}/pen/select", post(pen_select))
        .route("/api/sessions/{id}/pen/jog", post(pen_jog))
        .route("/api/sessions/{id}/pen/record", post(pen_record))
        .route("/api/sessions/{id}/pen/fit", post(pen_fit))
        .route("/api/sessions/{id}/drift", post(drift))
        .route("/api/sessions/{id}/drifts/{n}", get(drift_record))
        .route("/api/sessions/{id}/autotouch", post(autotouch))
        .route("/api/sessions/{id}/check", post(check))
        .route("/api/sessions/{id}/checks/{n}", get(check_report))
        .route("/api/sessions/{id}/dataset.json", get(export))
        .route("/api/sessions/{id}/calibration.json", get(calibration_file))
        .route("/api/stop", post(stop))
        .route("/ws/console", get(console_ws))
}

type ApiResult = Result<Response, ConsoleError>;

/// The status code of each kind of refusal.
fn status_of(kind: ErrorKind) -> StatusCode {
    match kind {
        ErrorKind::Invalid => StatusCode::BAD_REQUEST,
        ErrorKind::Conflict => StatusCode::CONFLICT,
        ErrorKind::NotFound => StatusCode::NOT_FOUND,
        ErrorKind::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        ErrorKind::Internal => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

/// `{"error": message}` with the kind's status; server errors are logged.
impl IntoResponse for ConsoleError {
    fn into_response(self) -> Response {
        let status = status_of(self.kind);
        if status.is_server_error() {
            tracing::error!(status = %status, error = %self.message, "console request failed");
        }
        (
            status,
            axum::Json(serde_json::json!({ "error": self.message })),
        )
            .into_response()
    }
}

/// An operator's request about one session: the token checked (a tablet's
/// gets 403), the console, the session id from the path and, where the route
/// has one, the number after it (`latest` → `None`). Every session handler
/// starts from this instead of repeating the extractors.
struct SessionCall {
    console: Arc<Console>,
    target: ActiveCalibration,
    id: String,
    n: Option<u32>,
}

#[derive(Deserialize)]
struct SessionPath {
    id: String,
    #[serde(default)]
    n: Option<String>,
}

impl<S> FromRequestParts<S> for SessionCall
where
    S: Send + Sync,
    Arc<Console>: FromRef<S>,
    ActiveCalibration: FromRef<S>,
{
    type Rejection = Response;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Response> {
        RequireOperator::from_request_parts(parts, state).await?;
        let Path(path) = Path::<SessionPath>::from_request_parts(parts, state)
            .await
            .map_err(IntoResponse::into_response)?;
        let n = match &path.n {
            Some(n) => number(n).map_err(IntoResponse::into_response)?,
            None => None,
        };
        Ok(Self {
            console: Arc::from_ref(state),
            target: ActiveCalibration::from_ref(state),
            id: path.id,
            n,
        })
    }
}

/// 200 with `value` as JSON.
fn ok(value: impl serde::Serialize) -> ApiResult {
    Ok(Json(value).into_response())
}

fn svg(text: String) -> ApiResult {
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], text).into_response())
}

fn body<T: DeserializeOwned + Default>(bytes: &Bytes) -> Result<T, ConsoleError> {
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Ok(T::default());
    }
    serde_json::from_slice(bytes)
        .map_err(|e| ConsoleError::invalid(format!("the request body is not valid: {e}")))
}

fn number(n: &str) -> Result<Option<u32>, ConsoleError> {
    if n == "latest" {
        return Ok(None);
    }
    n.parse()
        .map(Some)
        .map_err(|_| ConsoleError::invalid(format!("{n:?} is not a number (or `latest`)")))
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct LandmarkBody {
    landmark_id: Option<u32>,
}

fn landmark(bytes: &Bytes) -> Result<u32, ConsoleError> {
    body::<LandmarkBody>(bytes)?
        .landmark_id
        .ok_or_else(|| ConsoleError::invalid("say which landmark: {\"landmark_id\": m}"))
}

fn step(bytes: &Bytes) -> Result<Option<usize>, ConsoleError> {
    Ok(body::<PenStepRequest>(bytes)?.step)
}

async fn status(
    _: RequireOperator,
    State(console): State<Arc<Console>>,
    State(access): State<Arc<Access>>,
) -> ApiResult {
    let mut v = serde_json::to_value(console.status())
        .map_err(|e| ConsoleError::internal(e.to_string()))?;
    // In LAN mode the console shows the tablet's URL with its token.
    if let Access::Tokens(t) = &*access {
        v["tablet_token"] = t.tablet().into();
    }
    Ok(Json(v).into_response())
}

/// The tablet page's URL as the browser reached this daemon, with the
/// tablet's token in LAN mode, as a QR code to scan with the tablet.
async fn tablet_qr(
    _: RequireOperator,
    State(access): State<Arc<Access>>,
    headers: axum::http::HeaderMap,
) -> ApiResult {
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .ok_or_else(|| ConsoleError::invalid("the request has no Host header"))?;
    let url = match &*access {
        Access::Tokens(t) => format!("http://{host}/tablet?token={}", t.tablet()),
        Access::Open => format!("http://{host}/tablet"),
    };
    let code = qrcode::QrCode::new(url.as_bytes())
        .map_err(|e| ConsoleError::internal(format!("cannot encode the tablet URL: {e}")))?;
    let svg = code
        .render::<qrcode::render::svg::Color<'_>>()
        .min_dimensions(200, 200)
        .build();
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

async fn list_sessions(_: RequireOperator, State(console): State<Arc<Console>>) -> ApiResult {
    ok(console.list_sessions().await?)
}

async fn new_session(
    _: RequireOperator,
    State(console): State<Arc<Console>>,
    b: Bytes,
) -> ApiResult {
    let req: NewSession = body(&b)?;
    let info = console.new_session(req).await?;
    Ok((StatusCode::CREATED, Json(info)).into_response())
}

async fn view(c: SessionCall) -> ApiResult {
    ok(c.console.view(&c.id).await?)
}

/// A request that takes no fields: empty, or `{}`; anything else is refused
/// (a garbage body is a client bug, and must not move the arm or capture).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NoFields {}

async fn camera_check(
    _: RequireOperator,
    State(console): State<Arc<Console>>,
    b: Bytes,
) -> ApiResult {
    let NoFields {} = body(&b)?;
    ok(console.camera_check().await?)
}

async fn camera_check_overlay(
    _: RequireOperator,
    State(console): State<Arc<Console>>,
) -> ApiResult {
    let png = console.camera_check_overlay()?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        (*png).clone(),
    )
        .into_response())
}

async fn capture(c: SessionCall, b: Bytes) -> ApiResult {
    let NoFields {} = body(&b)?;
    ok(c.console.capture(&c.id).await?)
}

async fn capture_file(
    c: SessionCall,
    Path((_, n, file)): Path<(String, u32, String)>,
) -> ApiResult {
    let bytes = c.console.capture_file(&c.id, n, &file).await?;
    let ctype = if file.ends_with(".png") {
        "image/png"
    } else {
        "application/json"
    };
    Ok(([(header::CONTENT_TYPE, ctype)], bytes).into_response())
}

async fn select_landmark(c: SessionCall, b: Bytes) -> ApiResult {
    ok(c.console.select_landmark(&c.id, landmark(&b)?).await?)
}

async fn record(c: SessionCall, b: Bytes) -> ApiResult {
    ok(c.console.record(&c.id, landmark(&b)?).await?)
}

async fn jog(c: SessionCall, b: Bytes) -> ApiResult {
    ok(c.console.jog(&c.id, landmark(&b)?).await?)
}

async fn capture_pose(c: SessionCall, b: Bytes) -> ApiResult {
    let NoFields {} = body(&b)?;
    ok(c.console.go_to_capture_pose(&c.id).await?)
}

/// Fits the session, keeps the calibration and makes it the one the target
/// endpoint aims with (as after a pen fit), planar or 3-D.
async fn calibrate(c: SessionCall, b: Bytes) -> ApiResult {
    let req: CalibrateRequest = body(&b)?;
    let fitted = c.console.calibrate(&c.id, req).await?;
    match &fitted {
        Fitted::Planar(p) => aim_with(&c, &p.calibration),
        Fitted::ThreeD(t) => c.target.set_3d(t.calibration.clone()),
    }
    ok(fitted)
}

/// Makes `calibration` the one `/api/target` aims with, when the run-time
/// mapping supports its model.
fn aim_with(c: &SessionCall, calibration: &crate::calibration::Calibration) {
    match crate::usage::TargetMap::from_calibration(calibration) {
        Ok(map) => c.target.set(map),
        Err(e) => tracing::warn!("the target endpoint keeps its calibration: {e}"),
    }
}

async fn calibration(c: SessionCall) -> ApiResult {
    let (record, calibration) = c.console.calibration(&c.id, c.n).await?;
    ok(serde_json::json!({ "record": record, "calibration": calibration }))
}

async fn calibration_plot(
    c: SessionCall,
    Path((_, _, name)): Path<(String, String, String)>,
) -> ApiResult {
    let kind = name
        .strip_suffix(".svg")
        .and_then(PlotKind::from_name)
        .ok_or_else(|| {
            ConsoleError::not_found(format!(
                "no plot {name:?}: camera-tablet.svg, hand-stage1.svg or hand-stage2.svg"
            ))
        })?;
    let (_, calibration) = c.console.calibration(&c.id, c.n).await?;
    svg(plot(&calibration, kind))
}

async fn calibration_quality(c: SessionCall) -> ApiResult {
    ok(c.console.quality(&c.id, c.n).await?)
}

async fn calibration_quality_map(c: SessionCall) -> ApiResult {
    svg(c.console.quality_map(&c.id, c.n).await?)
}

/// The calibration report to keep (one self-contained HTML file), as a
/// download.
async fn calibration_report(c: SessionCall) -> ApiResult {
    let (record, calibration) = c.console.calibration(&c.id, c.n).await?;
    let quality = match c.console.quality(&c.id, Some(record.n)).await {
        Ok(q) => Some(q),
        Err(e) if e.kind == ErrorKind::NotFound => None,
        Err(e) => return Err(e),
    };
    let checks = c.console.checks_of(&c.id, record.n).await?;
    let title = format!("session {}, calibration {}", c.id, record.n);
    let html = crate::report::render(&crate::report::ReportInput {
        title: &title,
        calibration: &calibration,
        quality: quality.as_ref().map(|q| &q.report),
        fit_warnings: quality.as_ref().map_or(&[], |q| &q.fit_warnings),
        checks: Some(&checks),
    });
    Ok((
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8".to_owned()),
            (
                header::CONTENT_DISPOSITION,
                format!(
                    "attachment; filename=\"tabletcal-session-{}-calibration-{:03}-report.html\"",
                    c.id, record.n
                ),
            ),
        ],
        html,
    )
        .into_response())
}

async fn pen_start(c: SessionCall, b: Bytes) -> ApiResult {
    let req: PenStartRequest = body(&b)?;
    ok(c.console.start_pen(&c.id, req).await?)
}

async fn pen_select(c: SessionCall, b: Bytes) -> ApiResult {
    ok(c.console.select_pen_step(&c.id, step(&b)?).await?)
}

async fn pen_jog(c: SessionCall, b: Bytes) -> ApiResult {
    ok(c.console.jog_pen_step(&c.id, step(&b)?).await?)
}

async fn pen_record(c: SessionCall, b: Bytes) -> ApiResult {
    ok(c.console.record_pen_step(&c.id, step(&b)?).await?)
}

/// Fits the pen, keeps the calibration and makes it the one the target
/// endpoint aims with.
async fn pen_fit(c: SessionCall) -> ApiResult {
    let (fitted, calibration) = c.console.fit_pen(&c.id).await?;
    aim_with(&c, &calibration);
    ok(fitted)
}

async fn drift(c: SessionCall, b: Bytes) -> ApiResult {
    let req: DriftRequest = body(&b)?;
    ok(c.console.drift_check(&c.id, req).await?)
}

async fn drift_record(c: SessionCall) -> ApiResult {
    ok(c.console.drift_record(&c.id, c.n).await?)
}

async fn autotouch(c: SessionCall, b: Bytes) -> ApiResult {
    let req: AutoTouchRequest = body(&b)?;
    let started = c.console.start_autotouch(&c.id, req).await?;
    Ok((StatusCode::ACCEPTED, Json(started)).into_response())
}

async fn check(c: SessionCall, b: Bytes) -> ApiResult {
    let req: CheckRequest = body(&b)?;
    let (check_no, targets) = c.console.start_check(&c.id, req).await?;
    Ok((
        StatusCode::ACCEPTED,
        Json(serde_json::json!({ "check_no": check_no, "targets": targets })),
    )
        .into_response())
}

async fn check_report(c: SessionCall) -> ApiResult {
    ok(c.console.check_report(&c.id, c.n).await?)
}

async fn export(c: SessionCall) -> ApiResult {
    let text = c.console.export(&c.id).await?;
    let id = &c.id;
    Ok((
        [
            (header::CONTENT_TYPE, "application/json".to_owned()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"tabletcal-session-{id}-dataset.json\""),
            ),
        ],
        text,
    )
        .into_response())
}

/// The latest calibration of either model as a file (`tabletcal target`
/// and `tabletcal export` read both).
async fn calibration_file(c: SessionCall) -> ApiResult {
    let (text, n, suffix) = match c.console.any_calibration(&c.id, None).await? {
        AnyCalibration::Planar(r, cal) => (serde_json::to_string_pretty(&cal), r.n, ""),
        AnyCalibration::ThreeD(r, cal) => (serde_json::to_string_pretty(&cal), r.n, "-3d"),
    };
    let text = text.map_err(|e| ConsoleError::internal(e.to_string()))?;
    let id = &c.id;
    Ok((
        [
            (header::CONTENT_TYPE, "application/json".to_owned()),
            (
                header::CONTENT_DISPOSITION,
                format!(
                    "attachment; filename=\"tabletcal-session-{id}-calibration-{n:03}{suffix}.json\""
                ),
            ),
        ],
        text,
    )
        .into_response())
}

/// STOP reads no body and refuses none: whatever a panicked client sends,
/// the arm halts.
async fn stop(State(console): State<Arc<Console>>) -> ApiResult {
    let was_checking = console.stop().await?;
    Ok(Json(serde_json::json!({ "halted": true, "check_stopped": was_checking })).into_response())
}

async fn console_ws(
    _: RequireOperator,
    State(state): State<AppState>,
    ws: WebSocketUpgrade,
) -> Response {
    let limit = state.limits.max_message_bytes;
    ws.max_message_size(limit)
        .max_frame_size(limit)
        .on_upgrade(move |socket| serve_console(socket, state))
}

fn text(v: &impl serde::Serialize) -> Message {
    Message::Text(
        serde_json::to_string(v)
            .expect("console events serialise")
            .into(),
    )
}

/// One console connection: a hello with the status, then every event. The
/// connection counts as a watching console until it closes.
async fn serve_console(mut socket: WebSocket, state: AppState) {
    let console = state.console.clone();
    let _watching = console.console_connected();
    let mut events = console.subscribe();
    let hello = serde_json::json!({ "type": "hello", "status": console.status() });
    if socket.send(text(&hello)).await.is_err() {
        return;
    }
    loop {
        tokio::select! {
            () = state.shutdown.cancelled() => {
                let _ = socket
                    .send(Message::Close(Some(CloseFrame {
                        code: close_code::AWAY,
                        reason: "the daemon is shutting down".into(),
                    })))
                    .await;
                return;
            }
            e = events.recv() => match e {
                Ok(e) => {
                    if socket.send(text(&e)).await.is_err() {
                        return;
                    }
                }
                Err(RecvError::Lagged(n)) => {
                    let msg = serde_json::json!({
                        "type": "lagged",
                        "missed": n,
                        "status": console.status(),
                    });
                    if socket.send(text(&msg)).await.is_err() {
                        return;
                    }
                }
                Err(RecvError::Closed) => return,
            },
            m = socket.recv() => match m {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return,
                Some(Ok(_)) => {}
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use axum::body::{Body, to_bytes};
    use axum::http::{Request, StatusCode, header};
    use protocol::layout::{Layout, Screen};
    use protocol::tablet::{InputFilter, LandmarkSize};
    use tokio_util::sync::CancellationToken;
    use tokio_util::task::TaskTracker;
    use tower::ServiceExt;

    use crate::console::Console;
    use crate::devices::Devices;
    use crate::http::{self, Access, AppState, Limits, Tokens};
    use crate::session::SessionStore;
    use crate::tablet::TabletHub;

    fn app(access: Access, data_dir: Option<&std::path::Path>) -> axum::Router {
        let hub = TabletHub::new(
            Layout::paper(),
            Screen::SURFACE_PRO_7,
            LandmarkSize::CssPixel,
            InputFilter::PEN_ONLY,
        )
        .unwrap();
        let shutdown = CancellationToken::new();
        let store = data_dir.map(|d| SessionStore::open(d).unwrap());
        let console = Console::start(
            hub.clone(),
            Devices::none(),
            store,
            shutdown.clone(),
            TaskTracker::new(),
        );
        let state = AppState::new(hub, console, access, Limits::default(), shutdown);
        http::router(state)
    }

    async fn call(
        app: &axum::Router,
        method: &str,
        uri: &str,
        bearer: Option<&str>,
        body: &str,
    ) -> (StatusCode, String) {
        let mut req = Request::builder().method(method).uri(uri);
        if let Some(t) = bearer {
            req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
        }
        if !body.is_empty() {
            req = req.header(header::CONTENT_TYPE, "application/json");
        }
        let res = app
            .clone()
            .oneshot(req.body(Body::from(body.to_owned())).unwrap())
            .await
            .unwrap();
        let status = res.status();
        let bytes = to_bytes(res.into_body(), 1 << 20).await.unwrap();
        (status, String::from_utf8_lossy(&bytes).into_owned())
    }

    /// Every endpoint that moves the robot or changes what it will do.
    const MOVING: [(&str, &str, &str); 13] = [
        ("POST", "/api/sessions/001/capture", ""),
        ("POST", "/api/sessions/001/landmark", r#"{"landmark_id":0}"#),
        ("POST", "/api/sessions/001/record", r#"{"landmark_id":0}"#),
        ("POST", "/api/sessions/001/jog", r#"{"landmark_id":0}"#),
        ("POST", "/api/sessions/001/capture-pose", ""),
        ("POST", "/api/sessions/001/calibrate", "{}"),
        ("POST", "/api/sessions/001/check", "{}"),
        ("POST", "/api/sessions/001/pen/start", "{}"),
        ("POST", "/api/sessions/001/pen/select", r#"{"step":0}"#),
        ("POST", "/api/sessions/001/pen/jog", r#"{"step":0}"#),
        ("POST", "/api/sessions/001/pen/record", r#"{"step":0}"#),
        ("POST", "/api/sessions/001/pen/fit", ""),
        ("POST", "/api/sessions/001/drift", "{}"),
    ];

    #[tokio::test]
    async fn a_tablet_token_gets_403_on_every_robot_moving_endpoint() {
        let dir = std::env::temp_dir().join(format!("tabletcal-routes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let app = app(Access::Tokens(Tokens::new("op", "tab")), Some(&dir));
        let (s, body) = call(&app, "POST", "/api/sessions", Some("op"), "{}").await;
        assert_eq!(s, StatusCode::CREATED, "{body}");
        let mut all: Vec<(&str, &str, &str)> = MOVING.to_vec();
        all.extend([
            ("POST", "/api/sessions", "{}"),
            ("GET", "/ws/console", ""),
            ("GET", "/api/console/status", ""),
        ]);
        for (method, uri, body) in all {
            let (s, text) = call(&app, method, uri, Some("tab"), body).await;
            assert_eq!(s, StatusCode::FORBIDDEN, "{method} {uri}: {text}");
            assert!(text.contains("tablet's token cannot"), "{text}");
            let (s, _) = call(&app, method, uri, None, body).await;
            assert_eq!(
                s,
                StatusCode::UNAUTHORIZED,
                "{method} {uri} without a token"
            );
        }
        // With the operator's token they get past auth (to a refusal in
        // words here: this daemon has no robot and no camera).
        for (method, uri, body) in MOVING {
            let (s, text) = call(&app, method, uri, Some("op"), body).await;
            assert_ne!(s, StatusCode::FORBIDDEN, "{method} {uri}");
            assert_ne!(s, StatusCode::UNAUTHORIZED, "{method} {uri}");
            assert!(
                s.is_success() || text.contains("\"error\""),
                "{method} {uri}: {text}"
            );
        }
        // Anyone who can reach the daemon may halt the arm.
        let (s, text) = call(&app, "POST", "/api/stop", Some("tab"), "").await;
        assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE, "{text}");
        assert!(text.contains("robot not connected"), "{text}");
    }

    #[tokio::test]
    async fn refusals_say_what_is_missing() {
        let dir = std::env::temp_dir().join(format!("tabletcal-words-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let app = app(Access::Open, Some(&dir));
        let (s, _) = call(&app, "POST", "/api/sessions", None, r#"{"label":"a"}"#).await;
        assert_eq!(s, StatusCode::CREATED);
        let cases = [
            (
                "POST",
                "/api/sessions/001/capture",
                "",
                "camera not connected",
            ),
            (
                "POST",
                "/api/sessions/001/record",
                r#"{"landmark_id":0}"#,
                "robot not connected",
            ),
            (
                "POST",
                "/api/sessions/001/record",
                "{}",
                "say which landmark",
            ),
            (
                "POST",
                "/api/sessions/001/landmark",
                r#"{"landmark_id":99}"#,
                "no landmark 99",
            ),
            (
                "POST",
                "/api/sessions/001/jog",
                r#"{"landmark_id":0}"#,
                "no simulated operator",
            ),
            (
                "POST",
                "/api/sessions/001/check",
                "{}",
                "robot not connected",
            ),
            (
                "POST",
                "/api/sessions/001/calibrate",
                "{}",
                "no usable capture yet",
            ),
            (
                "GET",
                "/api/sessions/001/dataset.json",
                "",
                "no usable capture yet",
            ),
            ("GET", "/api/sessions/002", "", "no session \\\"002\\\""),
            ("GET", "/api/sessions/..%2Fx", "", "no session"),
            (
                "GET",
                "/api/sessions/001/calibrations/latest",
                "",
                "no calibration yet",
            ),
            (
                "POST",
                "/api/sessions/001/calibrate",
                "{\"model\":\"nope\"}",
                "not valid",
            ),
        ];
        for (method, uri, body, words) in cases {
            let (s, text) = call(&app, method, uri, None, body).await;
            assert!(s.is_client_error() || s.is_server_error(), "{uri}: {s}");
            assert!(text.contains(words), "{method} {uri}: {s} {text}");
        }
        let (s, text) = call(&app, "GET", "/api/sessions", None, "").await;
        assert_eq!(s, StatusCode::OK);
        assert!(text.contains("\"label\":\"a\""), "{text}");
        // Without a data directory sessions are refused, not lost.
        let app = app_without_store();
        let (s, text) = call(&app, "POST", "/api/sessions", None, "{}").await;
        assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE);
        assert!(text.contains("--data-dir"), "{text}");
    }

    fn app_without_store() -> axum::Router {
        app(Access::Open, None)
    }

    #[tokio::test]
    async fn the_console_page_and_its_assets_are_the_embedded_files() {
        let app = app(Access::Tokens(Tokens::new("op", "tab")), None);
        let (s, body) = call(&app, "GET", "/?token=op", None, "").await;
        assert_eq!(s, StatusCode::OK);
        let page = body.clone();
        assert!(
            body.contains(r#"<script type="module" src="/console/main.js?token=op">"#),
            "{body}"
        );
        assert!(body.contains(r#"href="/tablet?token=tab""#), "{body}");
        assert!(!body.contains("/tablet?token=op"), "{body}");
        // The quality report, the pen re-calibration and the drift check have their controls.
        for id in [
            "quality-result",
            "pen-start-btn",
            "pen-steps",
            "pen-record-btn",
            "pen-fit-btn",
            "drift-btn",
            "drift-result",
        ] {
            assert!(body.contains(&format!("id=\"{id}\"")), "{id}");
        }
        let js: String = super::assets::CONSOLE_MODULES
            .iter()
            .map(|(_, text)| *text)
            .collect();
        for wired in [
            "/pen/start",
            "/pen/record",
            "/pen/fit",
            "/drift",
            "/quality",
            "/capture-pose",
        ] {
            assert!(js.contains(wired), "{wired}");
        }
        // Every module main.js imports (directly or not) is served, as
        // JavaScript; an unknown one is a 404 that names it.
        for (name, text) in super::assets::CONSOLE_MODULES {
            // As the page's import map names it, token included.
            let mapped = format!(r#""/console/{name}":"/console/{name}?token=op""#);
            assert!(page.contains(&mapped), "{mapped}");
            let req = Request::get(format!("/console/{name}?token=op"))
                .body(Body::empty())
                .unwrap();
            let res = app.clone().oneshot(req).await.unwrap();
            assert_eq!(res.status(), StatusCode::OK, "{name}");
            assert_eq!(
                res.headers()[header::CONTENT_TYPE],
                "text/javascript; charset=utf-8",
                "{name}"
            );
            let body = to_bytes(res.into_body(), 1 << 20).await.unwrap();
            assert_eq!(std::str::from_utf8(&body).unwrap(), *text, "{name}");
            for import in text
                .split("from \"./")
                .skip(1)
                .chain(text.split("import \"./").skip(1))
            {
                let file = import.split('"').next().unwrap();
                assert!(
                    super::assets::CONSOLE_MODULES
                        .iter()
                        .any(|(n, _)| *n == file),
                    "{name} imports {file}, which is not embedded"
                );
            }
        }
        let (s, body) = call(&app, "GET", "/console/nope.js", Some("op"), "").await;
        assert_eq!(s, StatusCode::NOT_FOUND);
        assert!(body.contains("nope.js"), "{body}");
        let (s, body) = call(&app, "GET", "/console.css", Some("op"), "").await;
        assert_eq!(
            (s, body.as_str()),
            (StatusCode::OK, super::assets::CONSOLE_CSS)
        );
        let (s, body) = call(&app, "GET", "/api/console/status", Some("op"), "").await;
        assert_eq!(s, StatusCode::OK);
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["robot_connected"], false);
        assert_eq!(v["tablet_token"], "tab");
        let req = Request::get("/api/console/tablet-qr.svg")
            .header(header::HOST, "192.168.1.20:8080")
            .header(header::AUTHORIZATION, "Bearer op")
            .body(Body::empty())
            .unwrap();
        let res = app.clone().oneshot(req).await.unwrap();
        assert_eq!(res.status(), StatusCode::OK);
        let svg = to_bytes(res.into_body(), 1 << 20).await.unwrap();
        let svg = String::from_utf8(svg.to_vec()).unwrap();
        assert!(svg.contains("<svg"), "{svg}");
        let (s, _) = call(&app, "GET", "/api/console/tablet-qr.svg", Some("tab"), "").await;
        assert_eq!(s, StatusCode::FORBIDDEN);
    }
}
