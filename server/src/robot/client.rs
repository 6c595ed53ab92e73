//! Request/response on one b-CAP connection: allocates serials (1..65535,
//! wrapping to 1), sends one request, skips S_EXECUTING keep-alives and
//! replies with a stale serial, applies a per-read timeout (each keep-alive
//! restarts it, as in DENSO's clients) and an overall call deadline, and maps
//! failure HRESULTs to [`RobotError::Remote`]. One call at a time: `&mut self`.

use std::time::Duration;

use protocol::bcap::message::name_of;
use protocol::bcap::{HResult, Request, Response, Variant};
use tokio::io::{AsyncRead, AsyncWrite};

use super::RobotError;
use super::connection::Connection;

/// How a call failed, from the link's point of view.
#[derive(Debug)]
pub enum CallError {
    /// The controller answered (a failure HRESULT or an unusable reply); the
    /// connection is still good.
    Answered(RobotError),
    /// The link is no longer usable. `sent` says whether the request may
    /// have reached the controller.
    Link {
        /// The request may have been delivered.
        sent: bool,
        /// What happened.
        error: RobotError,
    },
}

/// One b-CAP session's transport.
#[derive(Debug)]
pub struct Client<S> {
    conn: Connection<S>,
    serial: u16,
    read_timeout: Duration,
    call_timeout: Duration,
    addr: String,
}

impl<S: AsyncRead + AsyncWrite + Unpin> Client<S> {
    /// A client on a connected stream. `read_timeout` bounds the wait for any
    /// packet (reply or keep-alive); `call_timeout` bounds the whole call.
    pub fn new(stream: S, addr: String, read_timeout: Duration, call_timeout: Duration) -> Self {
        Self {
            conn: Connection::new(stream),
            serial: 0,
            read_timeout,
            call_timeout,
            addr,
        }
    }

    /// The serial the next request will carry.
    pub fn next_serial(&self) -> u16 {
        if self.serial == u16::MAX {
            1
        } else {
            self.serial + 1
        }
    }

    /// Sets the serial counter so the next request carries `next` (tests of
    /// the wrap-around).
    pub fn set_next_serial(&mut self, next: u16) {
        self.serial = next.wrapping_sub(1);
    }

    fn link(&self, sent: bool, reason: String) -> CallError {
        CallError::Link {
            sent,
            error: RobotError::Link {
                addr: self.addr.clone(),
                reason,
            },
        }
    }

    /// Sends `req` and waits for its reply value (`None` for argc 0).
    pub async fn call(&mut self, req: &Request) -> Result<Option<Variant>, CallError> {
        let function = name_of(req.function_id());
        // Like DENSO's C client, the counter advances for every request sent.
        let serial = self.next_serial();
        self.serial = serial;
        if let Err(e) = self.conn.write_packet(&req.to_packet(serial)).await {
            // Part of the packet may have left: treat it as possibly sent.
            return Err(self.link(true, format!("sending {function}: {e}")));
        }
        let deadline = tokio::time::Instant::now() + self.call_timeout;
        loop {
            let limit = deadline.min(tokio::time::Instant::now() + self.read_timeout);
            let read = tokio::time::timeout_at(limit, self.conn.read_packet()).await;
            let packet = match read {
                Err(_) => {
                    let after = if limit == deadline {
                        self.call_timeout
                    } else {
                        self.read_timeout
                    };
                    return Err(CallError::Link {
                        sent: true,
                        error: RobotError::Timeout { function, after },
                    });
                }
                Ok(Err(e)) => return Err(self.link(true, format!("waiting for {function}: {e}"))),
                Ok(Ok(None)) => {
                    return Err(self.link(
                        true,
                        format!("controller closed the link during {function}"),
                    ));
                }
                Ok(Ok(Some(p))) => p,
            };
            if packet.serial != serial {
                tracing::debug!(
                    got = packet.serial,
                    want = serial,
                    "skipping stale b-CAP reply"
                );
                continue;
            }
            if HResult(packet.code) == HResult::S_EXECUTING {
                continue;
            }
            let reply = Response::from_packet(packet).map_err(|e| {
                CallError::Answered(RobotError::BadReply {
                    function,
                    reason: e.to_string(),
                })
            })?;
            if reply.hresult.is_error() {
                return Err(CallError::Answered(RobotError::Remote {
                    function,
                    hresult: reply.hresult,
                }));
            }
            return Ok(reply.value);
        }
    }

    /// The underlying connection (to shut the stream down).
    pub fn connection(&mut self) -> &mut Connection<S> {
        &mut self.conn
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::bcap::Packet;

    #[tokio::test]
    async fn serials_wrap_from_65535_to_1_and_keepalives_and_stale_replies_are_skipped() {
        let (a, b) = tokio::io::duplex(1024);
        let mut client = Client::new(
            a,
            "duplex".into(),
            Duration::from_secs(1),
            Duration::from_secs(5),
        );
        client.set_next_serial(65535);
        let mut server = Connection::new(b);
        let serve = async {
            for _ in 0..2 {
                let req = server.read_packet().await.unwrap().unwrap();
                let s = req.serial;
                server
                    .write_packet(&Response::executing(s).to_packet())
                    .await
                    .unwrap();
                let stale = Packet {
                    serial: s.wrapping_add(100),
                    reserved: 0,
                    code: 0,
                    args: vec![Variant::I4(999)],
                };
                server.write_packet(&stale).await.unwrap();
                server
                    .write_packet(&Response::ok(s, Some(Variant::I4(i32::from(s)))).to_packet())
                    .await
                    .unwrap();
            }
        };
        let calls = async {
            let a = client.call(&Request::ServiceStop).await.unwrap();
            let b = client.call(&Request::ServiceStop).await.unwrap();
            (a, b)
        };
        let ((), (a, b)) = tokio::join!(serve, calls);
        assert_eq!(a, Some(Variant::I4(65535)));
        assert_eq!(b, Some(Variant::I4(1)));
    }

    #[tokio::test]
    async fn a_silent_controller_times_out() {
        let (a, _b) = tokio::io::duplex(1024);
        let mut client = Client::new(
            a,
            "duplex".into(),
            Duration::from_millis(50),
            Duration::from_secs(5),
        );
        match client.call(&Request::ServiceStop).await {
            Err(CallError::Link {
                sent: true,
                error: RobotError::Timeout { .. },
            }) => {}
            other => panic!("{other:?}"),
        }
    }
}
