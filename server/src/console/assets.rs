//! The operator console's page, embedded from `web/console.*` (plain files, no
//! build step) and served with an explicit Content-Type and no caching.

use axum::Extension;
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};

use crate::http::auth::Presented;

/// `web/console.html`, with `{{QUERY}}` and `{{VERSION}}` placeholders.
pub const CONSOLE_HTML: &str = include_str!("../../../web/console.html");
/// `web/console.js`.
pub const CONSOLE_JS: &str = include_str!("../../../web/console.js");
/// `web/console.css`.
pub const CONSOLE_CSS: &str = include_str!("../../../web/console.css");

const NO_STORE: (header::HeaderName, &str) = (header::CACHE_CONTROL, "no-store");

/// The console page; asset links carry the token the request presented.
pub fn render_console_html(presented: &Presented) -> String {
    CONSOLE_HTML
        .replace("{{QUERY}}", &presented.query())
        .replace("{{VERSION}}", env!("CARGO_PKG_VERSION"))
}

pub(super) async fn console_html(Extension(presented): Extension<Presented>) -> Response {
    ([NO_STORE], Html(render_console_html(&presented))).into_response()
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
