//! The daemon's HTTP face: the axum router (tablet page and its assets, the
//! tablet WebSocket, a status API, the operator console's page, REST API and
//! event WebSocket ([`console`]), the run-time target ([`target`])), token
//! auth for LAN mode, the same-origin rules ([`origin`]), and the limits on
//! request size, message size, tablet connections, connections per peer and
//! in all, and header-read time ([`listener`]).
//!
//! [`router`] builds the whole app from an [`AppState`] and binds nothing, so
//! route tests call it with `tower::ServiceExt::oneshot` and no socket.
//! [`finish`] puts every route of [`routes`] (and any a test adds) behind the
//! same auth and limits. Handlers take the parts of the state they use as
//! axum sub-state (`FromRef`): the console's take the [`crate::console::Console`] alone.

pub mod assets;
pub mod auth;
pub mod console;
pub mod listener;
pub mod origin;
pub mod state;
mod tablet_ws;
pub mod target;

use axum::extract::State;
use axum::routing::get;
use axum::{Json, Router, middleware};
use tower_http::limit::RequestBodyLimitLayer;

use crate::tablet::HubStatus;
pub use auth::{Access, RequireOperator, Role, Tokens};
pub use state::{AppState, Limits};

/// The routes of this module, without auth or limits (see [`finish`]).
///
/// - `GET /`: the operator console, and its API (see [`console`]);
/// - `GET /tablet`, `/tablet.js`, `/tablet.css`: the tablet page;
/// - `GET /ws/tablet`: the tablet WebSocket (`protocol::tablet`);
/// - `GET /api/status`: [`HubStatus`] as JSON;
/// - `PUT`/`GET /api/target/calibration`, `POST /api/target`: the run-time target
///   ([`target`], operator token).
pub fn routes() -> Router<AppState> {
    Router::new()
        .merge(console::routes())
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
            state.access.clone(),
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

/// A number within `[lo, hi]`, or a sentence naming `field`: the one range
/// check of the requests' and the tablet hello's numbers.
pub(crate) fn plausible(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), String> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(format!(
            "{field} = {v} is not plausible (expected {lo} to {hi})"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::{Body, to_bytes};
    use axum::http::{Request, StatusCode, header};
    use axum::response::IntoResponse;
    use protocol::layout::{Layout, Screen};
    use protocol::tablet::{InputFilter, LandmarkSize};
    use tokio_util::sync::CancellationToken;
    use tower::ServiceExt;

    use crate::console::Console;
    use crate::tablet::TabletHub;

    fn state(access: Access) -> AppState {
        let hub = TabletHub::new(
            Layout::paper(),
            Screen::SURFACE_PRO_7,
            LandmarkSize::CssPixel,
            InputFilter::PEN_ONLY,
        )
        .unwrap();
        let shutdown = CancellationToken::new();
        let console = Console::start(
            hub.clone(),
            crate::devices::Devices::none(),
            None,
            shutdown.clone(),
            tokio_util::task::TaskTracker::new(),
        );
        AppState::new(hub, console, access, Limits::default(), shutdown)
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
