//! The daemon's HTTP face: the axum router (tablet page and its assets, the
//! tablet WebSocket, a status API), token auth for LAN mode, the same-origin
//! rules ([`origin`]), and the limits on request size, message size, tablet
//! connections, connections per peer and in all, and header-read time
//! ([`listener`]).
//!
//! [`router`] builds the whole app from an [`AppState`] and binds nothing, so
//! route tests call it with `tower::ServiceExt::oneshot` and no socket. Later
//! parts (the console) add their routes to [`routes`] and pass the result
//! through [`finish`], which puts every route behind the same auth and limits.

pub mod assets;
pub mod auth;
pub mod listener;
pub mod origin;
mod tablet_ws;
pub mod target;

use std::sync::Arc;
use std::time::Duration;

use axum::extract::State;
use axum::routing::get;
use axum::{Json, Router, middleware};
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tower_http::limit::RequestBodyLimitLayer;

use crate::console::Console;
use crate::devices::Devices;
use crate::tablet::{HubStatus, TabletHub};
pub use auth::{Access, RequireOperator, Role, Tokens};

/// Request, message and connection limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Tablet WebSocket connections served at once (one or two is normal).
    pub max_tablets: usize,
    /// Largest WebSocket message or frame, bytes.
    pub max_message_bytes: usize,
    /// Largest HTTP request body, bytes.
    pub max_body_bytes: usize,
    /// TCP connections served at once (browsers keep several open per
    /// page); beyond it the longest-idle one is closed ([`listener`]).
    pub max_connections: usize,
    /// TCP connections one peer address may hold at once; beyond it that
    /// peer's longest-idle one is closed.
    pub max_connections_per_peer: usize,
    /// How long a connection may take to send a request's header, from
    /// opening or from its previous response (so also the idle timeout).
    pub header_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_tablets: 4,
            max_message_bytes: protocol::tablet::MAX_MESSAGE_BYTES,
            max_body_bytes: 64 * 1024,
            max_connections: 128,
            max_connections_per_peer: 32,
            header_timeout: Duration::from_secs(10),
        }
    }
}

/// Everything the handlers share. Cheap to clone.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The tablets and what they show.
    pub hub: TabletHub,
    /// Token policy.
    pub access: Arc<Access>,
    /// Limits.
    pub limits: Limits,
    /// Cancelled when the daemon shuts down: WebSocket sessions close then.
    pub shutdown: CancellationToken,
    /// The calibration the target endpoint aims with (empty until loaded).
    pub calibration: target::ActiveCalibration,
    /// The robot, camera and guard box (none of them by default).
    pub devices: Devices,
    /// The operator console (sessions, capture, record, calibrate, check).
    pub console: Arc<Console>,
    /// The Host names besides its own address that name this daemon.
    pub hosts: Arc<origin::HostNames>,
    tablet_slots: Arc<Semaphore>,
}

impl AppState {
    /// State for a daemon serving `hub` under `access` with `limits`.
    pub fn new(
        hub: TabletHub,
        access: Access,
        limits: Limits,
        shutdown: CancellationToken,
    ) -> Self {
        Self {
            console: Console::new(hub.clone(), Devices::none(), None, shutdown.clone()),
            hub,
            access: Arc::new(access),
            limits,
            shutdown,
            calibration: target::ActiveCalibration::default(),
            devices: Devices::none(),
            hosts: Arc::default(),
            tablet_slots: Arc::new(Semaphore::new(limits.max_tablets)),
        }
    }

    /// The same state driving `devices`.
    pub fn with_devices(mut self, devices: Devices) -> Self {
        self.devices = devices;
        self
    }

    /// The same state answering to `hosts` too (see [`origin`]).
    pub fn with_hosts(mut self, hosts: origin::HostNames) -> Self {
        self.hosts = Arc::new(hosts);
        self
    }

    /// The same state with `console` (built over this state's hub).
    pub fn with_console(mut self, console: Arc<Console>) -> Self {
        self.console = console;
        self
    }
}

/// The routes of this module, without auth or limits (see [`finish`]).
///
/// - `GET /`: the operator console, and its API (see [`crate::console::routes`]);
/// - `GET /tablet`, `/tablet.js`, `/tablet.css`: the tablet page;
/// - `GET /ws/tablet`: the tablet WebSocket (`protocol::tablet`);
/// - `GET /api/status`: [`HubStatus`] as JSON;
/// - `PUT`/`GET /api/target/calibration`, `POST /api/target`: the run-time target
///   ([`target`], operator token).
pub fn routes() -> Router<AppState> {
    Router::new()
        .merge(crate::console::routes::routes())
        .route("/tablet", get(assets::tablet_html))
        .route("/tablet.js", get(assets::tablet_js))
        .route("/tablet.css", get(assets::tablet_css))
        .route("/ws/tablet", get(tablet_ws::tablet_ws))
        .route("/api/status", get(status))
        .merge(target::routes())
}

/// Puts `routes` behind token auth, the same-origin rules and the body-size
/// limit, and gives them `state`.
pub fn finish(routes: Router<AppState>, state: AppState) -> Router {
    let body_limit = state.limits.max_body_bytes;
    routes
        .layer(middleware::from_fn_with_state(
            state.clone(),
            auth::require_token,
        ))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            origin::same_origin,
        ))
        .layer(RequestBodyLimitLayer::new(body_limit))
        .with_state(state)
}

/// The daemon's whole app as it exists so far.
pub fn router(state: AppState) -> Router {
    finish(routes(), state)
}

async fn status(State(state): State<AppState>) -> Json<HubStatus> {
    Json(state.hub.status())
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::{Body, to_bytes};
    use axum::http::{Request, StatusCode, header};
    use axum::response::IntoResponse;
    use protocol::layout::{Layout, Screen};
    use protocol::tablet::{InputFilter, LandmarkSize};
    use tower::ServiceExt;

    fn state(access: Access) -> AppState {
        let hub = TabletHub::new(
            Layout::paper(),
            Screen::SURFACE_PRO_7,
            LandmarkSize::CssPixel,
            InputFilter::PEN_ONLY,
        )
        .unwrap();
        AppState::new(hub, access, Limits::default(), CancellationToken::new())
    }

    async fn get(app: Router, uri: &str, bearer: Option<&str>) -> (StatusCode, String, String) {
        let mut req = Request::get(uri);
        if let Some(t) = bearer {
            req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
        }
        let res = app.oneshot(req.body(Body::empty()).unwrap()).await.unwrap();
        let status = res.status();
        let ctype = res
            .headers()
            .get(header::CONTENT_TYPE)
            .map(|v| v.to_str().unwrap().to_owned())
            .unwrap_or_default();
        let body = to_bytes(res.into_body(), 1 << 20).await.unwrap();
        (status, ctype, String::from_utf8(body.to_vec()).unwrap())
    }

    #[tokio::test]
    async fn open_daemon_serves_the_embedded_page_and_assets() {
        let app = router(state(Access::Open));
        let (s, ctype, body) = get(app.clone(), "/tablet", None).await;
        assert_eq!(s, StatusCode::OK);
        assert!(ctype.starts_with("text/html"), "{ctype}");
        assert_eq!(body, assets::render_tablet_html(&auth::Presented(None)));
        assert!(body.contains(r#"src="/tablet.js""#), "{body}");
        let (s, ctype, body) = get(app.clone(), "/tablet.js", None).await;
        assert_eq!(
            (s, ctype.as_str()),
            (StatusCode::OK, "text/javascript; charset=utf-8")
        );
        assert_eq!(body, assets::TABLET_JS);
        let (s, ctype, body) = get(app.clone(), "/tablet.css", None).await;
        assert_eq!(
            (s, ctype.as_str()),
            (StatusCode::OK, "text/css; charset=utf-8")
        );
        assert_eq!(body, assets::TABLET_CSS);
        let (s, _, body) = get(app.clone(), "/", None).await;
        assert_eq!(s, StatusCode::OK);
        assert!(body.contains(r#"href="/tablet""#), "{body}");
        let (s, _, body) = get(app, "/api/status", None).await;
        assert_eq!(s, StatusCode::OK);
        let status: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert_eq!(status["show"]["phase"], "capture");
        assert_eq!(status["tablets"], serde_json::json!([]));
    }

    #[tokio::test]
    async fn lan_daemon_wants_a_token_on_every_route() {
        let tokens = Tokens::new("op-secret", "tab-secret");
        let app = router(state(Access::Tokens(tokens)));
        for uri in [
            "/",
            "/tablet",
            "/tablet.js",
            "/tablet.css",
            "/api/status",
            "/ws/tablet",
        ] {
            let (s, _, _) = get(app.clone(), uri, None).await;
            assert_eq!(s, StatusCode::UNAUTHORIZED, "{uri}");
            let (s, _, _) = get(app.clone(), &format!("{uri}?token=wrong"), None).await;
            assert_eq!(s, StatusCode::UNAUTHORIZED, "{uri} with a wrong token");
        }
        let (s, _, body) = get(app.clone(), "/tablet?token=tab-secret", None).await;
        assert_eq!(s, StatusCode::OK);
        // The page's assets are linked with the token it was opened with.
        assert!(
            body.contains(r#"src="/tablet.js?token=tab-secret""#),
            "{body}"
        );
        let (s, _, _) = get(app.clone(), "/api/status", Some("op-secret")).await;
        assert_eq!(s, StatusCode::OK);
        // The console links the tablet page with the tablet's token (the
        // console itself runs with the operator's, which it was opened with).
        let (s, _, body) = get(app, "/?token=op-secret", None).await;
        assert_eq!(s, StatusCode::OK);
        assert!(
            body.contains(r#"href="/tablet?token=tab-secret""#),
            "{body}"
        );
        assert!(!body.contains("/tablet?token=op-secret"), "{body}");
    }

    #[tokio::test]
    async fn a_tablet_token_is_forbidden_on_operator_routes() {
        async fn move_robot(_: RequireOperator) -> impl IntoResponse {
            "moved"
        }
        let tokens = Tokens::new("op-secret", "tab-secret");
        let st = state(Access::Tokens(tokens));
        let app = finish(
            routes().route("/api/move", axum::routing::get(move_robot)),
            st,
        );
        let (s, _, _) = get(app.clone(), "/api/move", Some("tab-secret")).await;
        assert_eq!(s, StatusCode::FORBIDDEN);
        let (s, _, body) = get(app.clone(), "/api/move", Some("op-secret")).await;
        assert_eq!((s, body.as_str()), (StatusCode::OK, "moved"));
        let (s, _, _) = get(app, "/api/move", None).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED);
    }

    #[tokio::test]
    async fn oversized_bodies_are_refused() {
        let app = router(state(Access::Open));
        let body = vec![b'x'; Limits::default().max_body_bytes + 1];
        let req = Request::post("/api/status")
            .header(header::CONTENT_LENGTH, body.len())
            .body(Body::from(body))
            .unwrap();
        let res = app.oneshot(req).await.unwrap();
        // GET-only route: 405 or 413 are both refusals; the limit must answer first.
        assert_eq!(res.status(), StatusCode::PAYLOAD_TOO_LARGE);
    }
}
