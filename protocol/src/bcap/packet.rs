//! b-CAP framing (spec §1.2): [`Packet`] ↔ bytes, pure.
//!
//! Decoding follows the tokio-util `Decoder` contract: [`decode`] takes the
//! connection's read buffer, returns `Ok(None)` when more bytes are needed,
//! `Err` when the stream is corrupt (the connection must be dropped), and
//! consumes bytes only when it returns a whole packet. Encoding writes into a
//! `BytesMut` that the connection sends with one `write_all`.

use bytes::{Buf, BufMut, BytesMut};

use super::variant::{Variant, VariantError};

/// Start of a packet.
pub const SOH: u8 = 0x01;
/// End of a packet.
pub const EOT: u8 = 0x04;
/// Header: SOH, length, serial, reserved, function/HRESULT, argc.
pub const HEADER_LEN: usize = 15;
/// An argument-less packet (header + EOT).
pub const MIN_LEN: usize = 16;
/// The largest packet we accept. DENSO's libraries impose no TCP limit; this
/// is the generous cap the spec recommends (§1.6) so a forged length cannot
/// make us buffer without bound.
pub const MAX_LEN: usize = 16 * 1024 * 1024;

/// One b-CAP packet, request or reply (they share the layout).
#[derive(Debug, Clone, PartialEq)]
pub struct Packet {
    /// 1..65535; a reply echoes its request's serial.
    pub serial: u16,
    /// "Version or retry count": 0 on TCP in both directions (§1.5).
    pub reserved: u16,
    /// Function ID in a request, HRESULT in a reply.
    pub code: i32,
    /// Arguments (request) or return values (reply: 0 or 1).
    pub args: Vec<Variant>,
}

/// Why a byte stream is not a b-CAP packet stream. Any of these means the
/// connection is out of step and must be dropped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    /// The first byte is not SOH.
    #[error("expected SOH (0x01) at the start of a packet, found 0x{0:02x}")]
    BadStart(u8),
    /// The length field is below 16 or above [`MAX_LEN`].
    #[error("packet length {0} is outside 16..={MAX_LEN}")]
    BadLength(u32),
    /// The byte at `length - 1` is not EOT.
    #[error("expected EOT (0x04) at the end of the packet, found 0x{0:02x}")]
    BadEnd(u8),
    /// An argument's length prefix runs past the packet end.
    #[error("argument {index} claims {len} bytes but only {left} remain in the packet")]
    ArgOverrun {
        /// Zero-based argument index.
        index: usize,
        /// The claimed length.
        len: u32,
        /// Bytes left before EOT.
        left: usize,
    },
    /// An argument's VARIANT is invalid.
    #[error("argument {index}: {source}")]
    BadArg {
        /// Zero-based argument index.
        index: usize,
        /// What was wrong with it.
        source: VariantError,
    },
    /// An argument's VARIANT is shorter than its length prefix says.
    #[error("argument {index} is {used} bytes but its length prefix says {len}")]
    ArgLength {
        /// Zero-based argument index.
        index: usize,
        /// Bytes the VARIANT used.
        used: usize,
        /// The length prefix.
        len: u32,
    },
    /// Bytes left between the last argument and EOT.
    #[error("{0} stray bytes after the last argument")]
    TrailingBytes(usize),
}

impl Packet {
    /// The exact length on the wire.
    pub fn encoded_len(&self) -> usize {
        MIN_LEN + self.args.iter().map(|a| 4 + a.encoded_len()).sum::<usize>()
    }

    /// Appends the wire form to `out`.
    pub fn encode(&self, out: &mut BytesMut) {
        let len = self.encoded_len();
        out.reserve(len);
        out.put_u8(SOH);
        out.put_u32_le(len as u32);
        out.put_u16_le(self.serial);
        out.put_u16_le(self.reserved);
        out.put_i32_le(self.code);
        out.put_u16_le(self.args.len() as u16);
        for arg in &self.args {
            out.put_u32_le(arg.encoded_len() as u32);
            arg.encode(out);
        }
        out.put_u8(EOT);
    }

    /// The wire form as a fresh buffer.
    pub fn to_bytes(&self) -> BytesMut {
        let mut out = BytesMut::with_capacity(self.encoded_len());
        self.encode(&mut out);
        out
    }
}

/// Decodes one packet from the front of `buf` (see the module docs for the
/// contract). Never panics, whatever the bytes.
pub fn decode(buf: &mut BytesMut) -> Result<Option<Packet>, PacketError> {
    let Some(&first) = buf.first() else {
        return Ok(None);
    };
    if first != SOH {
        return Err(PacketError::BadStart(first));
    }
    if buf.len() < 5 {
        return Ok(None);
    }
    let len = u32::from_le_bytes([buf[1], buf[2], buf[3], buf[4]]);
    if (len as usize) < MIN_LEN || len as usize > MAX_LEN {
        return Err(PacketError::BadLength(len));
    }
    let len_usize = len as usize;
    if buf.len() < len_usize {
        buf.reserve(len_usize - buf.len());
        return Ok(None);
    }
    let packet = parse_frame(&buf[..len_usize])?;
    buf.advance(len_usize);
    Ok(Some(packet))
}

/// Parses one complete frame (`frame.len()` equals its length field).
fn parse_frame(frame: &[u8]) -> Result<Packet, PacketError> {
    let end = frame[frame.len() - 1];
    if end != EOT {
        return Err(PacketError::BadEnd(end));
    }
    let serial = u16::from_le_bytes([frame[5], frame[6]]);
    let reserved = u16::from_le_bytes([frame[7], frame[8]]);
    let code = i32::from_le_bytes([frame[9], frame[10], frame[11], frame[12]]);
    let argc = u16::from_le_bytes([frame[13], frame[14]]) as usize;
    let body = &frame[HEADER_LEN..frame.len() - 1];
    let mut pos = 0;
    // Each argument is at least 10 bytes, so argc cannot force a big
    // allocation past what the frame could hold.
    let mut args = Vec::with_capacity(argc.min(body.len() / 10));
    for index in 0..argc {
        let left = body.len() - pos;
        if left < 4 {
            return Err(PacketError::ArgOverrun {
                index,
                len: 4,
                left,
            });
        }
        let arg_len = u32::from_le_bytes([body[pos], body[pos + 1], body[pos + 2], body[pos + 3]]);
        pos += 4;
        let left = body.len() - pos;
        if arg_len as usize > left {
            return Err(PacketError::ArgOverrun {
                index,
                len: arg_len,
                left,
            });
        }
        let slice = &body[pos..pos + arg_len as usize];
        let (value, used) =
            Variant::decode(slice).map_err(|source| PacketError::BadArg { index, source })?;
        if used != slice.len() {
            return Err(PacketError::ArgLength {
                index,
                used,
                len: arg_len,
            });
        }
        args.push(value);
        pos += arg_len as usize;
    }
    if pos != body.len() {
        return Err(PacketError::TrailingBytes(body.len() - pos));
    }
    Ok(Packet {
        serial,
        reserved,
        code,
        args,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bcap::variant::Array;

    fn unhex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn an_argument_less_packet_is_sixteen_bytes() {
        let p = Packet {
            serial: 17,
            reserved: 0,
            code: 2,
            args: vec![],
        };
        assert_eq!(
            p.to_bytes().as_ref(),
            unhex("01100000001100000002000000000004").as_slice()
        );
    }

    #[test]
    fn partial_input_needs_more_bytes_and_consumes_nothing() {
        let bytes = unhex("011a000000050000000000000001000600000000000100000004");
        for cut in 0..bytes.len() {
            let mut buf = BytesMut::from(&bytes[..cut]);
            assert_eq!(decode(&mut buf), Ok(None), "cut at {cut}");
            assert_eq!(buf.len(), cut);
        }
        let mut buf = BytesMut::from(bytes.as_slice());
        let p = decode(&mut buf).unwrap().unwrap();
        assert_eq!(p.args, vec![Variant::Empty]);
        assert!(buf.is_empty());
    }

    #[test]
    fn garbage_is_a_corrupt_stream() {
        let mut buf = BytesMut::from(&b"GET / HTTP/1.1\r\n"[..]);
        assert_eq!(decode(&mut buf), Err(PacketError::BadStart(b'G')));
        let mut buf = BytesMut::from(&[1u8, 5, 0, 0, 0][..]);
        assert_eq!(decode(&mut buf), Err(PacketError::BadLength(5)));
        let mut bad_end = unhex("01100000001100000002000000000004");
        bad_end[15] = 0;
        let mut buf = BytesMut::from(bad_end.as_slice());
        assert_eq!(decode(&mut buf), Err(PacketError::BadEnd(0)));
    }

    #[test]
    fn arg_length_must_match_the_variant() {
        let p = Packet {
            serial: 1,
            reserved: 0,
            code: 64,
            args: vec![Variant::Array(Array::I4(vec![1, 2]))],
        };
        let mut bytes = p.to_bytes().to_vec();
        // Claim 2 bytes fewer than the VARIANT: the VARIANT then overruns.
        bytes[15] -= 2;
        let mut buf = BytesMut::from(bytes.as_slice());
        assert!(decode(&mut buf).is_err());
    }
}
