//! The operator console's page, embedded from `web/console.html`,
//! `web/console.css` and the ES modules in `web/console/` (plain files, no
//! build step: one module per section plus the shared `api.js`), served with
//! an explicit Content-Type and no caching.

use axum::Extension;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};

use crate::http::auth::{Access, Presented};
use crate::http::state::AppState;

/// `web/console.html`, with `{{QUERY}}` (the operator's token the page was
/// opened with), `{{TABLET_QUERY}}` (the tablet's token, for the link to the
/// tablet page), `{{IMPORT_MAP}}` and `{{VERSION}}` placeholders.
pub const CONSOLE_HTML: &str = include_str!("../../../../web/console.html");
/// `web/console/*.js`, by file name: the page loads `main.js`, which imports
/// the rest. A new section of the console is one more entry here.
pub const CONSOLE_MODULES: &[(&str, &str)] = &[
    ("main.js", include_str!("../../../../web/console/main.js")),
    ("api.js", include_str!("../../../../web/console/api.js")),
    (
        "header.js",
        include_str!("../../../../web/console/header.js"),
    ),
    (
        "sessions.js",
        include_str!("../../../../web/console/sessions.js"),
    ),
    (
        "capture.js",
        include_str!("../../../../web/console/capture.js"),
    ),
    (
        "record.js",
        include_str!("../../../../web/console/record.js"),
    ),
    (
        "calibrate.js",
        include_str!("../../../../web/console/calibrate.js"),
    ),
    ("check.js", include_str!("../../../../web/console/check.js")),
    (
        "autotouch.js",
        include_str!("../../../../web/console/autotouch.js"),
    ),
    ("pen.js", include_str!("../../../../web/console/pen.js")),
    ("drift.js", include_str!("../../../../web/console/drift.js")),
    ("steps.js", include_str!("../../../../web/console/steps.js")),
    (
        "export.js",
        include_str!("../../../../web/console/export.js"),
    ),
];
/// `web/console.css`.
pub const CONSOLE_CSS: &str = include_str!("../../../../web/console.css");

const NO_STORE: (header::HeaderName, &str) = (header::CACHE_CONTROL, "no-store");

/// The console page: its asset and API links carry the token the request
/// presented; the link to the tablet page carries the tablet's token (never
/// the operator's: a tablet opened with it could move the robot).
pub fn render_console_html(presented: &Presented, access: &Access) -> String {
    let tablet = match access {
        Access::Tokens(t) => Presented(Some(t.tablet().to_owned())).query(),
        Access::Open => String::new(),
    };
    let query = presented.query();
    CONSOLE_HTML
        .replace("{{TABLET_QUERY}}", &tablet)
        .replace("{{IMPORT_MAP}}", &import_map(&query))
        .replace("{{QUERY}}", &query)
        .replace("{{VERSION}}", env!("CARGO_PKG_VERSION"))
}

/// The page's import map: every module's URL with `query` (the token), so
/// that the modules' relative imports (`./api.js`) carry it as `main.js`'s
/// own URL does; `</` cannot occur in it (hex tokens, fixed file names).
fn import_map(query: &str) -> String {
    let imports: serde_json::Map<String, serde_json::Value> = CONSOLE_MODULES
        .iter()
        .map(|(name, _)| {
            (
                format!("/console/{name}"),
                format!("/console/{name}{query}").into(),
            )
        })
        .collect();
    serde_json::json!({ "imports": imports }).to_string()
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

/// One of [`CONSOLE_MODULES`] as `text/javascript` (what a module script
/// must be served as), or 404 naming the file.
pub(super) async fn console_module(Path(file): Path<String>) -> Response {
    match CONSOLE_MODULES.iter().find(|(name, _)| *name == file) {
        Some((_, text)) => (
            [
                (header::CONTENT_TYPE, "text/javascript; charset=utf-8"),
                NO_STORE,
            ],
            *text,
        )
            .into_response(),
        None => (
            StatusCode::NOT_FOUND,
            [NO_STORE],
            format!("the console has no module {file:?}"),
        )
            .into_response(),
    }
}

pub(super) async fn console_css() -> Response {
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8"), NO_STORE],
        CONSOLE_CSS,
    )
        .into_response()
}
