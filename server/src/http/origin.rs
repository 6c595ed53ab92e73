//! Same-origin rules, so that a web page the operator's browser opens
//! elsewhere cannot use the daemon (a cross-site POST moved the arm
//! on a loopback daemon, and DNS rebinding worked).
//!
//! For every request that came through [`super::listener`]:
//! - **Host must name this daemon**: the address the connection reached
//!   (`127.0.0.1:8080`, `192.168.1.20:8080`), `localhost` on a loopback
//!   address, or the `--public-host` name, with this daemon's port. A page on
//!   `evil.example` whose name resolves to this machine (DNS rebinding) sends
//!   `Host: evil.example` and is refused (421).
//!
//! For state-changing requests (anything but GET, HEAD, OPTIONS) and for
//! WebSocket upgrades:
//! - **Origin**, when present (browsers always send it on these), must be
//!   this daemon's own pages' origin, `http://` + the request's Host; a
//!   browser's `Sec-Fetch-Site: cross-site` or `same-site` is refused too (403).
//! - **A body must say it is JSON**: `Content-Type: application/json`, which a
//!   cross-site form or a no-CORS fetch cannot send, unless the request
//!   carries an `Authorization` header (which they cannot send either). A
//!   request without a body needs neither, so `curl -X POST …/api/stop` works
//!   (415 otherwise).
//!
//! Programs that are not browsers (the simulated tablet, a robot program,
//! curl) send no Origin and pass; the tablet page on the LAN is served by
//! this daemon, so its Origin and Host are this daemon's.

use axum::extract::{Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::listener::ConnInfo;

/// Which Host names, besides the address a connection reached, name this
/// daemon.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct HostNames {
    /// `--public-host` (a name or address, optionally with `:port`).
    pub public_host: Option<String>,
}

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// 421, 403 or 415.
    pub status: StatusCode,
    /// A sentence saying what was wrong.
    pub message: String,
}

impl Refusal {
    fn new(status: StatusCode, message: String) -> Self {
        Self { status, message }
    }
}

/// Middleware: applies the module's rules, answering the refusal in words.
pub async fn same_origin(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let info = request.extensions().get::<ConnInfo>().copied();
    match check(&state.hosts, info, request.method(), request.headers()) {
        Ok(()) => next.run(request).await,
        Err(r) => {
            tracing::warn!(status = %r.status, why = %r.message, "request refused");
            (r.status, r.message).into_response()
        }
    }
}

/// The module's rules for one request; `info` is `None` for a request that
/// did not come through the listener (a router driven in a unit test), which
/// skips the Host rule only.
///
/// # Errors
/// The [`Refusal`] to answer.
pub fn check(
    names: &HostNames,
    info: Option<ConnInfo>,
    method: &Method,
    headers: &HeaderMap,
) -> Result<(), Refusal> {
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    if let Some(info) = info {
        check_host(names, info, host)?;
    }
    let upgrade = headers
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
    let changes_state = !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS);
    if !(changes_state || upgrade) {
        return Ok(());
    }
    if let Some(site) = headers.get("sec-fetch-site").and_then(|v| v.to_str().ok())
        && (site.eq_ignore_ascii_case("cross-site") || site.eq_ignore_ascii_case("same-site"))
    {
        return Err(Refusal::new(
            StatusCode::FORBIDDEN,
            format!(
                "a page of another site ({site}) cannot do this: open the console from this daemon"
            ),
        ));
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("(not text)");
        let own = host.map(|h| format!("http://{h}"));
        if !own.is_some_and(|own| own.eq_ignore_ascii_case(origin)) {
            return Err(Refusal::new(
                StatusCode::FORBIDDEN,
                format!(
                    "Origin {} is not this daemon's: only its own pages may do this",
                    shorten(origin)
                ),
            ));
        }
    }
    if changes_state && !upgrade {
        check_body_type(headers)?;
    }
    Ok(())
}

fn check_body_type(headers: &HeaderMap) -> Result<(), Refusal> {
    let ctype = headers
        .get(header::CONTENT_TYPE)
        .map(|v| v.to_str().unwrap_or("(not text)"));
    let json = ctype.is_some_and(|c| {
        let media = c.split(';').next().unwrap_or("").trim();
        media.eq_ignore_ascii_case("application/json")
            || (media.len() > 5 && media[media.len() - 5..].eq_ignore_ascii_case("+json"))
    });
    if json || headers.contains_key(header::AUTHORIZATION) {
        return Ok(());
    }
    let has_body = headers.contains_key(header::TRANSFER_ENCODING)
        || headers
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|n| n.trim() != "0");
    if ctype.is_none() && !has_body {
        return Ok(());
    }
    Err(Refusal::new(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        format!(
            "the body must be sent as Content-Type: application/json (got {})",
            ctype.map_or_else(|| "none".to_owned(), shorten)
        ),
    ))
}

fn check_host(names: &HostNames, info: ConnInfo, host: Option<&str>) -> Result<(), Refusal> {
    let Some(host) = host else {
        return Err(Refusal::new(
            StatusCode::BAD_REQUEST,
            "the request has no Host header".into(),
        ));
    };
    if names_this_daemon(names, info, host) {
        return Ok(());
    }
    Err(Refusal::new(
        StatusCode::MISDIRECTED_REQUEST,
        format!(
            "Host {} does not name this daemon: use http://{}{} (or start it with --public-host NAME)",
            shorten(host),
            bracketed(info.local.ip()),
            port_suffix(info.local.port()),
        ),
    ))
}

fn names_this_daemon(names: &HostNames, info: ConnInfo, host: &str) -> bool {
    let host = host.trim();
    if let Some(public) = &names.public_host
        && public.contains(':')
        && !public.starts_with('[')
        && public.eq_ignore_ascii_case(host)
    {
        // `--public-host name:port` (a forwarded port) matches as given.
        return true;
    }
    let Some((name, port)) = split_host(host) else {
        return false;
    };
    if port != info.local.port() {
        return false;
    }
    let ip = info.local.ip();
    let name_ok = name.eq_ignore_ascii_case(&bracketed(ip))
        || (ip.is_loopback() && name.eq_ignore_ascii_case("localhost"))
        || names
            .public_host
            .as_deref()
            .is_some_and(|p| p.eq_ignore_ascii_case(name));
    // An IPv4 peer on a dual-stack socket arrives as ::ffff:a.b.c.d.
    let mapped_ok = match ip {
        std::net::IpAddr::V6(v6) => v6
            .to_ipv4_mapped()
            .is_some_and(|v4| name.eq_ignore_ascii_case(&v4.to_string())),
        std::net::IpAddr::V4(_) => false,
    };
    name_ok || mapped_ok
}

/// `name` and port of a Host value (port 80 when absent); `None` if malformed.
fn split_host(host: &str) -> Option<(&str, u16)> {
    let (name, port) = if let Some(rest) = host.strip_prefix('[') {
        let end = rest.find(']')?;
        let name = &host[..end + 2];
        match &rest[end + 1..] {
            "" => (name, None),
            p => (name, Some(p.strip_prefix(':')?)),
        }
    } else {
        match host.rsplit_once(':') {
            Some((n, p)) => (n, Some(p)),
            None => (host, None),
        }
    };
    let port = match port {
        Some(p) => p.parse().ok()?,
        None => 80,
    };
    (!name.is_empty()).then_some((name, port))
}

fn bracketed(ip: std::net::IpAddr) -> String {
    match ip {
        std::net::IpAddr::V6(v6) => format!("[{v6}]"),
        std::net::IpAddr::V4(v4) => v4.to_string(),
    }
}

fn port_suffix(port: u16) -> String {
    if port == 80 {
        String::new()
    } else {
        format!(":{port}")
    }
}

/// A header value for a message: quoted, at most 80 characters.
fn shorten(v: &str) -> String {
    let cut: String = v.chars().take(80).collect();
    if cut.len() < v.len() {
        format!("{cut:?}…")
    } else {
        format!("{cut:?}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn info(local: &str) -> Option<ConnInfo> {
        Some(ConnInfo {
            local: local.parse().unwrap(),
            peer: "127.0.0.1:50000".parse().unwrap(),
        })
    }

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, HeaderValue::from_str(v).unwrap());
        }
        h
    }

    fn status(
        names: &HostNames,
        local: &str,
        method: Method,
        pairs: &[(&'static str, &str)],
    ) -> StatusCode {
        match check(names, info(local), &method, &headers(pairs)) {
            Ok(()) => StatusCode::OK,
            Err(r) => r.status,
        }
    }

    #[test]
    fn host_must_name_this_daemon() {
        let none = HostNames::default();
        let lo = "127.0.0.1:8080";
        for ok in ["127.0.0.1:8080", "localhost:8080", "LOCALHOST:8080"] {
            assert_eq!(
                status(&none, lo, Method::GET, &[("host", ok)]),
                StatusCode::OK,
                "{ok}"
            );
        }
        for bad in [
            "evil.example:8080",
            "127.0.0.1:9999",
            "127.0.0.1",
            "",
            ":8080",
        ] {
            assert_eq!(
                status(&none, lo, Method::GET, &[("host", bad)]),
                StatusCode::MISDIRECTED_REQUEST,
                "{bad}"
            );
        }
        assert_eq!(status(&none, lo, Method::GET, &[]), StatusCode::BAD_REQUEST);
        let lan = "192.168.1.20:8080";
        assert_eq!(
            status(&none, lan, Method::GET, &[("host", "localhost:8080")]),
            StatusCode::MISDIRECTED_REQUEST
        );
        let named = HostNames {
            public_host: Some("cell-pc.local".into()),
        };
        for ok in ["192.168.1.20:8080", "cell-pc.local:8080"] {
            assert_eq!(
                status(&named, lan, Method::GET, &[("host", ok)]),
                StatusCode::OK
            );
        }
        assert_eq!(
            status(&none, "[::1]:8080", Method::GET, &[("host", "[::1]:8080")]),
            StatusCode::OK
        );
    }

    #[test]
    fn state_changes_and_upgrades_need_this_daemons_origin_and_json() {
        let n = HostNames::default();
        let lo = "127.0.0.1:8080";
        let host = ("host", "127.0.0.1:8080");
        let json = ("content-type", "application/json");
        let len = ("content-length", "17");
        let post = |pairs: &[(&'static str, &str)]| status(&n, lo, Method::POST, pairs);
        assert_eq!(
            post(&[host, json, len, ("origin", "http://127.0.0.1:8080")]),
            StatusCode::OK
        );
        assert_eq!(post(&[host, json, len]), StatusCode::OK);
        assert_eq!(post(&[host]), StatusCode::OK, "no body needs no type");
        assert_eq!(
            post(&[host, json, ("origin", "http://evil.example")]),
            StatusCode::FORBIDDEN
        );
        assert_eq!(
            post(&[host, json, ("origin", "null")]),
            StatusCode::FORBIDDEN
        );
        assert_eq!(
            post(&[host, json, ("sec-fetch-site", "cross-site")]),
            StatusCode::FORBIDDEN
        );
        for form in [
            "text/plain",
            "application/x-www-form-urlencoded",
            "multipart/form-data; boundary=x",
        ] {
            assert_eq!(
                post(&[host, ("content-type", form), len]),
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "{form}"
            );
        }
        assert_eq!(post(&[host, len]), StatusCode::UNSUPPORTED_MEDIA_TYPE);
        assert_eq!(
            post(&[
                host,
                ("content-type", "text/plain"),
                len,
                ("authorization", "Bearer t")
            ]),
            StatusCode::OK
        );
        let ws = [host, ("upgrade", "websocket")];
        assert_eq!(status(&n, lo, Method::GET, &ws), StatusCode::OK);
        let foreign = [
            host,
            ("upgrade", "websocket"),
            ("origin", "http://evil.example"),
        ];
        assert_eq!(status(&n, lo, Method::GET, &foreign), StatusCode::FORBIDDEN);
        // A plain GET from another page is harmless (it cannot read the answer).
        let get = [host, ("origin", "http://evil.example")];
        assert_eq!(status(&n, lo, Method::GET, &get), StatusCode::OK);
    }
}
