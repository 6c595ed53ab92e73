//! The operator console's page, embedded from `web/console.*` (plain files, no
//! build step) and served with an explicit Content-Type and no caching.

use axum::Extension;
use axum::extract::State;
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};

use crate::http::auth::Presented;
use crate::http::{Access, AppState};

/// `web/console.html`, with `{{QUERY}}` (the operator's token the page was
/// opened with), `{{TABLET_QUERY}}` (the tablet's token, for the link to the
/// tablet page) and `{{VERSION}}` placeholders.
pub const CONSOLE_HTML: &str = include_str!("../../../web/console.html");
/// `web/console.js`.
pub const CONSOLE_JS: &str = include_str!("../../../web/console.js");
/// `web/console.css`.
pub const CONSOLE_CSS: &str = include_str!("../../../web/console.css");

const NO_STORE: (header::HeaderName, &str) = (header::CACHE_CONTROL, "no-store");

/// The console page: its asset and API links carry the token the request
/// presented; the link to the tablet page carries the tablet's token (never
/// the operator's: a tablet opened with it could move the robot).
pub fn render_console_html(presented: &Presented, access: &Access) -> String {
    let tablet = match access {
        Access::Tokens(t) => Presented(Some(t.tablet().to_owned())).query(),
        Access::Open => String::new(),
    };
    CONSOLE_HTML
        .replace("{{TABLET_QUERY}}", &tablet)
        .replace("{{QUERY}}", &presented.query())
        .replace("{{VERSION}}", env!("CARGO_PKG_VERSION"))
}

pub(super) async fn console_html(
    State(state): State<AppState>,
    Extension(presented): Extension<Presented>,
) -> Response {
    (
        [NO_STORE],
        Html(render_console_html(&presented, &state.access)),
    )
        .into_response()
}

pub(super) async fn console_js() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/javascript; charset=utf-8"),
            NO_STORE,
        ],
        CONSOLE_JS,
    )
        .into_response()
}

pub(super) async fn console_css() -> Response {
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8"), NO_STORE],
        CONSOLE_CSS,
    )
        .into_response()
}
