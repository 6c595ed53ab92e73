//! DENSO b-CAP, pure (spec: DENSO's own client and reference server code):
//!
//! - [`packet`]: framing, bytes ↔ [`Packet`], with the decoder contract
//!   `Ok(None)` = need more bytes, `Err` = corrupt stream.
//! - [`variant`]: every VARIANT type, arrays and nested VARIANT arrays.
//! - [`message`]: typed [`Request`]s and [`Response`]s, Service_Start options.
//! - [`hresult`]: HRESULTs as data, with names for the known codes.
//! - [`pose`]: Robot_Move pose literals (string and VARIANT forms).
//!
//! No tokio, no sockets, no logging here: the connection lives in the server.

pub mod hresult;
pub mod message;
pub mod packet;
pub mod pose;
pub mod variant;

pub use hresult::HResult;
pub use message::{Request, Response, ServiceOptions};
pub use packet::{Packet, PacketError};
pub use pose::{MovePose, Pass, PoseKind};
pub use variant::{Array, Variant, VariantError};

/// The default b-CAP TCP port.
pub const DEFAULT_PORT: u16 = 5007;

#[cfg(test)]
mod golden;
#[cfg(test)]
mod props;
