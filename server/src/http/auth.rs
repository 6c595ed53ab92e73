//! Who may talk to the daemon. On loopback the daemon is [`Access::Open`]; on a
//! LAN address every page, WebSocket and API request must present a token
//! created at start, either as `?token=…` or as `Authorization: Bearer …`.
//!
//! There are two tokens with two [`Role`]s from the start: the operator's (the
//! console; may move the robot) and the tablet's (the tablet page; may only
//! show landmarks and report contacts). A request without a valid token gets 401;
//! a tablet token on an operator-only endpoint gets 403 ([`RequireOperator`]).

use std::fmt;
use std::sync::Arc;

use axum::extract::{FromRequestParts, Request, State};
use axum::http::request::Parts;
use axum::http::{StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// What a request's token allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The operator at the console: everything, including robot motion.
    Operator,
    /// A tablet page: the page, its assets, its WebSocket, status.
    Tablet,
}

/// The token a request presented (empty on an open daemon). Handlers that
/// render links (the tablet page's asset URLs) repeat it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Presented(pub Option<String>);

impl Presented {
    /// `?token=…` to append to a same-origin URL, or `""` when none is needed.
    pub fn query(&self) -> String {
        match &self.0 {
            Some(t) => format!("?token={t}"),
            None => String::new(),
        }
    }
}

/// The two random tokens of a LAN daemon.
#[derive(Clone, PartialEq, Eq)]
pub struct Tokens {
    operator: String,
    tablet: String,
}

// Never print a token by accident (logs, panics): only on purpose, via the getters.
impl fmt::Debug for Tokens {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Tokens { .. }")
    }
}

/// The system's random source failed.
#[derive(Debug, thiserror::Error)]
#[error("cannot create an access token: the system random source failed: {0}")]
pub struct TokenError(String);

impl Tokens {
    /// Two fresh 128-bit tokens from the operating system's random source.
    ///
    /// # Errors
    /// [`TokenError`] when the system random source fails.
    pub fn generate() -> Result<Self, TokenError> {
        Ok(Self {
            operator: random_hex()?,
            tablet: random_hex()?,
        })
    }

    /// Fixed tokens (tests; a deployment that manages its own secrets).
    pub fn new(operator: impl Into<String>, tablet: impl Into<String>) -> Self {
        Self {
            operator: operator.into(),
            tablet: tablet.into(),
        }
    }

    /// The operator's token.
    pub fn operator(&self) -> &str {
        &self.operator
    }

    /// The tablet's token.
    pub fn tablet(&self) -> &str {
        &self.tablet
    }

    /// The role a presented token grants, if any.
    pub fn role_of(&self, presented: &str) -> Option<Role> {
        if constant_time_eq(presented.as_bytes(), self.operator.as_bytes()) {
            Some(Role::Operator)
        } else if constant_time_eq(presented.as_bytes(), self.tablet.as_bytes()) {
            Some(Role::Tablet)
        } else {
            None
        }
    }
}

fn random_hex() -> Result<String, TokenError> {
    use rand::TryRng;
    let mut bytes = [0u8; 16];
    rand::rngs::SysRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| TokenError(e.to_string()))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compares without an early exit, so response timing does not leak how much of
/// a guessed token was right.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Whether requests need a token.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Access {
    /// No token (loopback only: the daemon refuses to serve a LAN address open).
    Open,
    /// Every request needs one of these tokens.
    Tokens(Tokens),
}

/// The token in `?token=` or in `Authorization: Bearer`, if any.
fn presented_token(parts: &Parts) -> Option<String> {
    let from_query = parts.uri.query().and_then(|q| {
        q.split('&')
            .find_map(|pair| pair.strip_prefix("token="))
            .map(str::to_owned)
    });
    from_query.or_else(|| {
        parts
            .headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(|t| t.trim().to_owned())
    })
}

/// Middleware: resolves the request's [`Role`] (and [`Presented`] token) or
/// answers 401.
pub async fn require_token(
    State(access): State<Arc<Access>>,
    request: Request,
    next: Next,
) -> Response {
    let (mut parts, body) = request.into_parts();
    let (role, presented) = match &*access {
        Access::Open => (Role::Operator, None),
        Access::Tokens(tokens) => {
            let Some(token) = presented_token(&parts) else {
                return unauthorized(
                    "this daemon is on the network: add ?token=… from the daemon's start-up message",
                );
            };
            let Some(role) = tokens.role_of(&token) else {
                return unauthorized(
                    "the token is not valid for this daemon (it changes at every start)",
                );
            };
            (role, Some(token))
        }
    };
    parts.extensions.insert(role);
    parts.extensions.insert(Presented(presented));
    next.run(Request::from_parts(parts, body)).await
}

fn unauthorized(why: &'static str) -> Response {
    (
        StatusCode::UNAUTHORIZED,
        [(header::WWW_AUTHENTICATE, "Bearer")],
        why,
    )
        .into_response()
}

/// Extractor for endpoints that move the robot: rejects a tablet's token with 403.
#[derive(Debug, Clone, Copy)]
pub struct RequireOperator;

impl<S: Send + Sync> FromRequestParts<S> for RequireOperator {
    type Rejection = Response;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        match parts.extensions.get::<Role>() {
            Some(Role::Operator) => Ok(RequireOperator),
            Some(Role::Tablet) => Err((
                StatusCode::FORBIDDEN,
                "a tablet's token cannot do this: use the operator's token",
            )
                .into_response()),
            // Only reachable if a route was mounted outside `http::finish`.
            None => Err(unauthorized("no token was checked for this request")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_tokens_are_distinct_128_bit_hex() {
        let t = Tokens::generate().unwrap();
        assert_eq!(t.operator().len(), 32);
        assert!(t.operator().chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(t.operator(), t.tablet());
        assert_eq!(t.role_of(t.operator()), Some(Role::Operator));
        assert_eq!(t.role_of(t.tablet()), Some(Role::Tablet));
        assert_eq!(t.role_of(""), None);
        assert_eq!(t.role_of(&t.operator()[..31]), None);
        assert!(!format!("{t:?}").contains(t.operator()));
    }
}
