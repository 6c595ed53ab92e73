//! Buffered b-CAP packet I/O over any byte stream (TCP in production,
//! `tokio::io::duplex` in unit tests). The only place where b-CAP bytes meet a
//! socket; both the client and the simulated controller use it.

use bytes::BytesMut;
use protocol::bcap::{Packet, PacketError, packet};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

/// Why a connection can no longer be used.
#[derive(Debug, thiserror::Error)]
pub enum ConnectionError {
    /// The socket failed.
    #[error("b-CAP link I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The peer sent bytes that are not a b-CAP packet stream.
    #[error("b-CAP stream corrupt: {0}")]
    Corrupt(#[from] PacketError),
    /// The peer closed the link in the middle of a packet.
    #[error("b-CAP peer closed the link mid-packet ({0} bytes buffered)")]
    TruncatedAtClose(usize),
}

/// A b-CAP packet stream.
#[derive(Debug)]
pub struct Connection<S> {
    stream: S,
    read_buf: BytesMut,
    write_buf: BytesMut,
}

impl<S: AsyncRead + AsyncWrite + Unpin> Connection<S> {
    /// Wraps a connected stream.
    pub fn new(stream: S) -> Self {
        Self {
            stream,
            read_buf: BytesMut::with_capacity(4096),
            write_buf: BytesMut::with_capacity(4096),
        }
    }

    /// Reads the next packet; `Ok(None)` if the peer closed cleanly between
    /// packets.
    ///
    /// # Cancel safety
    /// Cancel-safe: partial input stays in the connection's buffer, so a
    /// `select!` that drops this future loses no bytes.
    pub async fn read_packet(&mut self) -> Result<Option<Packet>, ConnectionError> {
        loop {
            if let Some(p) = packet::decode(&mut self.read_buf)? {
                tracing::trace!(serial = p.serial, code = p.code, "b-CAP packet in");
                return Ok(Some(p));
            }
            if self.stream.read_buf(&mut self.read_buf).await? == 0 {
                return if self.read_buf.is_empty() {
                    Ok(None)
                } else {
                    Err(ConnectionError::TruncatedAtClose(self.read_buf.len()))
                };
            }
        }
    }

    /// Writes one packet with a single `write_all` (DENSO's Python client
    /// over-reads if a packet arrives in pieces, spec §8.3).
    ///
    /// # Cancel safety
    /// Not cancel-safe: a cancelled write may leave half a packet on the wire;
    /// drop the connection if that happens.
    pub async fn write_packet(&mut self, p: &Packet) -> Result<(), ConnectionError> {
        self.write_buf.clear();
        p.encode(&mut self.write_buf);
        tracing::trace!(serial = p.serial, code = p.code, bytes = ?&self.write_buf[..], "b-CAP packet out");
        self.stream.write_all(&self.write_buf).await?;
        self.stream.flush().await?;
        Ok(())
    }

    /// The underlying stream (to shut it down).
    pub fn get_mut(&mut self) -> &mut S {
        &mut self.stream
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::bcap::Variant;

    #[tokio::test]
    async fn packets_cross_a_duplex_and_garbage_is_an_error() {
        let (a, b) = tokio::io::duplex(64);
        let mut a = Connection::new(a);
        let mut b = Connection::new(b);
        let p = Packet {
            serial: 7,
            reserved: 0,
            code: 64,
            args: vec![Variant::bstr(
                "a string longer than the 64-byte duplex buffer, to split it",
            )],
        };
        let (w, r) = tokio::join!(a.write_packet(&p), b.read_packet());
        w.unwrap();
        assert_eq!(r.unwrap(), Some(p));
        a.get_mut().write_all(b"junk").await.unwrap();
        assert!(matches!(
            b.read_packet().await,
            Err(ConnectionError::Corrupt(_))
        ));
        drop(a);
    }

    #[tokio::test]
    async fn close_between_packets_is_clean_and_mid_packet_is_not() {
        let (a, b) = tokio::io::duplex(64);
        drop(a);
        assert!(Connection::new(b).read_packet().await.unwrap().is_none());
        let (mut a, b) = tokio::io::duplex(64);
        a.write_all(&[1, 30, 0, 0, 0, 1]).await.unwrap();
        drop(a);
        assert!(matches!(
            Connection::new(b).read_packet().await,
            Err(ConnectionError::TruncatedAtClose(6))
        ));
    }
}
