//! The embedded web assets (plain files from `web/`, compiled into the binary so
//! that `cargo build` is the whole build) and the handlers that serve them with
//! an explicit Content-Type and no caching (a stale tablet page would speak an
//! old protocol).

use axum::Extension;
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};

use super::auth::Presented;

/// `web/tablet.html`, with `{{QUERY}}` and `{{VERSION}}` placeholders.
pub const TABLET_HTML: &str = include_str!("../../../web/tablet.html");
/// `web/tablet.js`.
pub const TABLET_JS: &str = include_str!("../../../web/tablet.js");
/// `web/tablet.css`.
pub const TABLET_CSS: &str = include_str!("../../../web/tablet.css");

/// The page version the tablet reports in its hello.
pub const PAGE_VERSION: &str = env!("CARGO_PKG_VERSION");

const NO_STORE: (header::HeaderName, &str) = (header::CACHE_CONTROL, "no-store");

/// The tablet page; asset links carry the token the request presented.
pub fn render_tablet_html(presented: &Presented) -> String {
    TABLET_HTML
        .replace("{{QUERY}}", &presented.query())
        .replace("{{VERSION}}", PAGE_VERSION)
}

pub(super) async fn tablet_html(Extension(presented): Extension<Presented>) -> Response {
    ([NO_STORE], Html(render_tablet_html(&presented))).into_response()
}

pub(super) async fn tablet_js() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/javascript; charset=utf-8"),
            NO_STORE,
        ],
        TABLET_JS,
    )
        .into_response()
}

pub(super) async fn tablet_css() -> Response {
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8"), NO_STORE],
        TABLET_CSS,
    )
        .into_response()
}
