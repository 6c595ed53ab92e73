//! The b-CAP VARIANT: every value type of spec §2 as a Rust enum, with its own
//! pure encode/decode (`u16 vt` + `u32 count` + payload, little-endian).
//!
//! This module owns only the value layer. It knows nothing about packets, the
//! top-level `arg_len` prefix (that belongs to [`super::packet`]) or sockets.

use std::fmt;

use bytes::{BufMut, BytesMut};

/// VT_ARRAY: OR-ed into a base type for a one-dimensional array (spec §2).
pub const VT_ARRAY: u16 = 0x2000;

/// How deep VT_VARIANT arrays may nest before the decoder calls the input
/// corrupt. Real traffic nests two levels (a pose inside a Move argument); the
/// limit only protects the decoder's stack from hostile input.
pub const MAX_NESTING: usize = 16;

/// VARIANT type codes (spec §2 table).
#[allow(missing_docs)]
pub mod vt {
    pub const EMPTY: u16 = 0x0000;
    pub const NULL: u16 = 0x0001;
    pub const I2: u16 = 0x0002;
    pub const I4: u16 = 0x0003;
    pub const R4: u16 = 0x0004;
    pub const R8: u16 = 0x0005;
    pub const CY: u16 = 0x0006;
    pub const DATE: u16 = 0x0007;
    pub const BSTR: u16 = 0x0008;
    pub const ERROR: u16 = 0x000A;
    pub const BOOL: u16 = 0x000B;
    pub const VARIANT: u16 = 0x000C;
    pub const UI1: u16 = 0x0011;
    pub const UI2: u16 = 0x0012;
    pub const UI4: u16 = 0x0013;
    pub const I8: u16 = 0x0014;
    pub const UI8: u16 = 0x0015;
}

/// One b-CAP value. Scalars carry count 1 on the wire; arrays are [`Array`].
#[derive(Debug, Clone, PartialEq)]
pub enum Variant {
    /// VT_EMPTY: "no parameter" / "nothing returned".
    Empty,
    /// VT_NULL.
    Null,
    /// VT_I2.
    I2(i16),
    /// VT_I4 (every object handle travels as this).
    I4(i32),
    /// VT_R4.
    R4(f32),
    /// VT_R8.
    R8(f64),
    /// VT_CY: raw currency value (×10000).
    Cy(i64),
    /// VT_DATE: OLE date, days since 1899-12-30.
    Date(f64),
    /// VT_BSTR: UTF-16LE on the wire, no terminator.
    Bstr(String),
    /// VT_ERROR: an SCODE.
    Error(i32),
    /// VT_BOOL: −1 = true, 0 = false (any non-zero decodes as true).
    Bool(bool),
    /// VT_UI1.
    Ui1(u8),
    /// VT_UI2.
    Ui2(u16),
    /// VT_UI4 (DENSO's ROS2 driver sends handles as this).
    Ui4(u32),
    /// VT_I8.
    I8(i64),
    /// VT_UI8.
    Ui8(u64),
    /// Any `base | VT_ARRAY`.
    Array(Array),
}

/// A one-dimensional array (lower bound 0) of one base type.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub enum Array {
    I2(Vec<i16>),
    I4(Vec<i32>),
    R4(Vec<f32>),
    R8(Vec<f64>),
    Cy(Vec<i64>),
    Date(Vec<f64>),
    Bstr(Vec<String>),
    Error(Vec<i32>),
    Bool(Vec<bool>),
    /// VT_VARIANT|VT_ARRAY: heterogeneous, each element a full nested VARIANT
    /// with no length prefix.
    Variant(Vec<Variant>),
    /// VT_UI1|VT_ARRAY: a byte string.
    Ui1(Vec<u8>),
    Ui2(Vec<u16>),
    Ui4(Vec<u32>),
    I8(Vec<i64>),
    Ui8(Vec<u64>),
}

/// Why bytes are not a valid VARIANT.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VariantError {
    /// The input ended inside a VARIANT.
    #[error("VARIANT truncated: needed {needed} more bytes at offset {offset}")]
    Truncated {
        /// Where the read started.
        offset: usize,
        /// How many bytes were missing.
        needed: usize,
    },
    /// A type code this codec (and DENSO's libraries) does not support.
    #[error("unsupported VARIANT type 0x{0:04x}")]
    UnsupportedType(u16),
    /// A scalar whose count is not 1.
    #[error("scalar VARIANT type 0x{vt:04x} has count {count}, expected 1")]
    ScalarCount {
        /// The type code.
        vt: u16,
        /// The count on the wire.
        count: u32,
    },
    /// A BSTR whose byte length is odd or whose UTF-16 is invalid.
    #[error("invalid BSTR at offset {offset}: {reason}")]
    BadString {
        /// Where the string payload started.
        offset: usize,
        /// What was wrong.
        reason: &'static str,
    },
    /// VT_VARIANT arrays nested deeper than [`MAX_NESTING`].
    #[error("VARIANT arrays nested deeper than {MAX_NESTING}")]
    TooDeep,
}

impl Variant {
    /// The wire type code (with VT_ARRAY for arrays).
    pub fn vt(&self) -> u16 {
        match self {
            Variant::Empty => vt::EMPTY,
            Variant::Null => vt::NULL,
            Variant::I2(_) => vt::I2,
            Variant::I4(_) => vt::I4,
            Variant::R4(_) => vt::R4,
            Variant::R8(_) => vt::R8,
            Variant::Cy(_) => vt::CY,
            Variant::Date(_) => vt::DATE,
            Variant::Bstr(_) => vt::BSTR,
            Variant::Error(_) => vt::ERROR,
            Variant::Bool(_) => vt::BOOL,
            Variant::Ui1(_) => vt::UI1,
            Variant::Ui2(_) => vt::UI2,
            Variant::Ui4(_) => vt::UI4,
            Variant::I8(_) => vt::I8,
            Variant::Ui8(_) => vt::UI8,
            Variant::Array(a) => a.base_vt() | VT_ARRAY,
        }
    }

    /// A BSTR from anything string-like.
    pub fn bstr(s: impl Into<String>) -> Self {
        Variant::Bstr(s.into())
    }

    /// The value as an integer, for handles and codes, from any integer type
    /// (servers must accept handles as I2/I4/UI4/…, spec §3).
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Variant::I2(v) => Some(v.into()),
            Variant::I4(v) => Some(v.into()),
            Variant::Ui1(v) => Some(v.into()),
            Variant::Ui2(v) => Some(v.into()),
            Variant::Ui4(v) => Some(v.into()),
            Variant::I8(v) => Some(v),
            Variant::Ui8(v) => i64::try_from(v).ok(),
            Variant::Error(v) => Some(v.into()),
            _ => None,
        }
    }

    /// The value as a number, leniently: integers, floats, booleans and
    /// numeric strings (DENSO servers coerce parameter types, spec §5.2).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Variant::R4(v) => Some(f64::from(*v)),
            Variant::R8(v) | Variant::Date(v) => Some(*v),
            Variant::Bool(b) => Some(if *b { 1.0 } else { 0.0 }),
            Variant::Bstr(s) => s.trim().parse().ok(),
            other => other.as_i64().map(|v| v as f64),
        }
    }

    /// The value as a list of numbers: a numeric array, a VARIANT array of
    /// numbers, or a single number. `None` if any element is not numeric.
    pub fn as_f64_vec(&self) -> Option<Vec<f64>> {
        match self {
            Variant::Array(a) => a.as_f64_vec(),
            Variant::Empty => Some(Vec::new()),
            scalar => scalar.as_f64().map(|v| vec![v]),
        }
    }

    /// Appends the wire form (vt, count, payload) to `out`.
    pub fn encode(&self, out: &mut BytesMut) {
        out.put_u16_le(self.vt());
        match self {
            Variant::Array(a) => {
                out.put_u32_le(a.len() as u32);
                a.encode_payload(out);
            }
            scalar => {
                out.put_u32_le(1);
                scalar.encode_scalar_payload(out);
            }
        }
    }

    /// The number of bytes [`Variant::encode`] writes.
    pub fn encoded_len(&self) -> usize {
        6 + match self {
            Variant::Array(a) => a.payload_len(),
            scalar => scalar.scalar_payload_len(),
        }
    }

    fn scalar_payload_len(&self) -> usize {
        match self {
            Variant::Empty | Variant::Null | Variant::Array(_) => 0,
            Variant::Ui1(_) => 1,
            Variant::I2(_) | Variant::Bool(_) | Variant::Ui2(_) => 2,
            Variant::I4(_) | Variant::R4(_) | Variant::Error(_) | Variant::Ui4(_) => 4,
            Variant::R8(_)
            | Variant::Cy(_)
            | Variant::Date(_)
            | Variant::I8(_)
            | Variant::Ui8(_) => 8,
            Variant::Bstr(s) => 4 + 2 * s.encode_utf16().count(),
        }
    }

    fn encode_scalar_payload(&self, out: &mut BytesMut) {
        match self {
            Variant::Empty | Variant::Null | Variant::Array(_) => {}
            Variant::I2(v) => out.put_i16_le(*v),
            Variant::I4(v) | Variant::Error(v) => out.put_i32_le(*v),
            Variant::R4(v) => out.put_f32_le(*v),
            Variant::R8(v) | Variant::Date(v) => out.put_f64_le(*v),
            Variant::Cy(v) | Variant::I8(v) => out.put_i64_le(*v),
            Variant::Bstr(s) => put_bstr(out, s),
            Variant::Bool(b) => out.put_i16_le(if *b { -1 } else { 0 }),
            Variant::Ui1(v) => out.put_u8(*v),
            Variant::Ui2(v) => out.put_u16_le(*v),
            Variant::Ui4(v) => out.put_u32_le(*v),
            Variant::Ui8(v) => out.put_u64_le(*v),
        }
    }

    /// Decodes exactly one VARIANT from the start of `input`, returning it and
    /// the number of bytes it used. Never panics, whatever the bytes.
    pub fn decode(input: &[u8]) -> Result<(Variant, usize), VariantError> {
        let mut r = Reader { buf: input, pos: 0 };
        let v = decode_variant(&mut r, 0)?;
        Ok((v, r.pos))
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Variant::Bstr(s) => write!(f, "{s:?}"),
            other => write!(f, "{other:?}"),
        }
    }
}

impl Array {
    /// The base type code (without VT_ARRAY).
    pub fn base_vt(&self) -> u16 {
        match self {
            Array::I2(_) => vt::I2,
            Array::I4(_) => vt::I4,
            Array::R4(_) => vt::R4,
            Array::R8(_) => vt::R8,
            Array::Cy(_) => vt::CY,
            Array::Date(_) => vt::DATE,
            Array::Bstr(_) => vt::BSTR,
            Array::Error(_) => vt::ERROR,
            Array::Bool(_) => vt::BOOL,
            Array::Variant(_) => vt::VARIANT,
            Array::Ui1(_) => vt::UI1,
            Array::Ui2(_) => vt::UI2,
            Array::Ui4(_) => vt::UI4,
            Array::I8(_) => vt::I8,
            Array::Ui8(_) => vt::UI8,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Array::I2(v) => v.len(),
            Array::I4(v) | Array::Error(v) => v.len(),
            Array::R4(v) => v.len(),
            Array::R8(v) | Array::Date(v) => v.len(),
            Array::Cy(v) | Array::I8(v) => v.len(),
            Array::Bstr(v) => v.len(),
            Array::Bool(v) => v.len(),
            Array::Variant(v) => v.len(),
            Array::Ui1(v) => v.len(),
            Array::Ui2(v) => v.len(),
            Array::Ui4(v) => v.len(),
            Array::Ui8(v) => v.len(),
        }
    }

    /// True if the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The elements as numbers (see [`Variant::as_f64_vec`]).
    pub fn as_f64_vec(&self) -> Option<Vec<f64>> {
        Some(match self {
            Array::I2(v) => v.iter().map(|&x| x.into()).collect(),
            Array::I4(v) | Array::Error(v) => v.iter().map(|&x| x.into()).collect(),
            Array::R4(v) => v.iter().map(|&x| x.into()).collect(),
            Array::R8(v) | Array::Date(v) => v.clone(),
            Array::Cy(v) | Array::I8(v) => v.iter().map(|&x| x as f64).collect(),
            Array::Bool(v) => v.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect(),
            Array::Ui1(v) => v.iter().map(|&x| x.into()).collect(),
            Array::Ui2(v) => v.iter().map(|&x| x.into()).collect(),
            Array::Ui4(v) => v.iter().map(|&x| x.into()).collect(),
            Array::Ui8(v) => v.iter().map(|&x| x as f64).collect(),
            Array::Bstr(v) => v
                .iter()
                .map(|s| s.trim().parse().ok())
                .collect::<Option<_>>()?,
            Array::Variant(v) => v.iter().map(Variant::as_f64).collect::<Option<_>>()?,
        })
    }

    fn payload_len(&self) -> usize {
        match self {
            Array::I2(v) => 2 * v.len(),
            Array::Bool(v) => 2 * v.len(),
            Array::Ui2(v) => 2 * v.len(),
            Array::I4(v) | Array::Error(v) => 4 * v.len(),
            Array::R4(v) => 4 * v.len(),
            Array::Ui4(v) => 4 * v.len(),
            Array::R8(v) | Array::Date(v) => 8 * v.len(),
            Array::Cy(v) | Array::I8(v) => 8 * v.len(),
            Array::Ui8(v) => 8 * v.len(),
            Array::Ui1(v) => v.len(),
            Array::Bstr(v) => v.iter().map(|s| 4 + 2 * s.encode_utf16().count()).sum(),
            Array::Variant(v) => v.iter().map(Variant::encoded_len).sum(),
        }
    }

    fn encode_payload(&self, out: &mut BytesMut) {
        match self {
            Array::I2(v) => v.iter().for_each(|&x| out.put_i16_le(x)),
            Array::I4(v) | Array::Error(v) => v.iter().for_each(|&x| out.put_i32_le(x)),
            Array::R4(v) => v.iter().for_each(|&x| out.put_f32_le(x)),
            Array::R8(v) | Array::Date(v) => v.iter().for_each(|&x| out.put_f64_le(x)),
            Array::Cy(v) | Array::I8(v) => v.iter().for_each(|&x| out.put_i64_le(x)),
            Array::Bstr(v) => v.iter().for_each(|s| put_bstr(out, s)),
            Array::Bool(v) => v
                .iter()
                .for_each(|&b| out.put_i16_le(if b { -1 } else { 0 })),
            Array::Variant(v) => v.iter().for_each(|e| e.encode(out)),
            Array::Ui1(v) => out.put_slice(v),
            Array::Ui2(v) => v.iter().for_each(|&x| out.put_u16_le(x)),
            Array::Ui4(v) => v.iter().for_each(|&x| out.put_u32_le(x)),
            Array::Ui8(v) => v.iter().for_each(|&x| out.put_u64_le(x)),
        }
    }
}

fn put_bstr(out: &mut BytesMut, s: &str) {
    let units = s.encode_utf16().count();
    out.put_u32_le((2 * units) as u32);
    for u in s.encode_utf16() {
        out.put_u16_le(u);
    }
}

/// A bounds-checked cursor: every read either succeeds or reports how many
/// bytes were missing, so hostile lengths cannot cause a panic or a huge
/// allocation.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], VariantError> {
        let left = self.buf.len() - self.pos;
        if n > left {
            return Err(VariantError::Truncated {
                offset: self.pos,
                needed: n - left,
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], VariantError> {
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }
    fn u16(&mut self) -> Result<u16, VariantError> {
        self.array().map(u16::from_le_bytes)
    }
    fn u32(&mut self) -> Result<u32, VariantError> {
        self.array().map(u32::from_le_bytes)
    }
    fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
    /// Checks that `count` elements of at least `min_size` bytes can fit, so
    /// a forged count cannot make us reserve gigabytes.
    fn fits(&self, count: u32, min_size: usize) -> Result<usize, VariantError> {
        let count = count as usize;
        let need = count.saturating_mul(min_size);
        if need > self.remaining() {
            return Err(VariantError::Truncated {
                offset: self.pos,
                needed: need - self.remaining(),
            });
        }
        Ok(count)
    }
    fn bstr(&mut self) -> Result<String, VariantError> {
        let len = self.u32()? as usize;
        let offset = self.pos;
        if len % 2 != 0 {
            return Err(VariantError::BadString {
                offset,
                reason: "odd byte length",
            });
        }
        let bytes = self.take(len)?;
        let units: Vec<u16> = bytes
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        String::from_utf16(&units).map_err(|_| VariantError::BadString {
            offset,
            reason: "invalid UTF-16",
        })
    }
}

fn decode_variant(r: &mut Reader<'_>, depth: usize) -> Result<Variant, VariantError> {
    if depth > MAX_NESTING {
        return Err(VariantError::TooDeep);
    }
    let vt_code = r.u16()?;
    let count = r.u32()?;
    if vt_code & VT_ARRAY != 0 {
        return decode_array(r, vt_code & !VT_ARRAY, vt_code, count, depth).map(Variant::Array);
    }
    if count != 1 {
        // VT_VARIANT without VT_ARRAY is not a valid scalar either.
        if vt_code > vt::UI8 || vt_code == vt::VARIANT {
            return Err(VariantError::UnsupportedType(vt_code));
        }
        return Err(VariantError::ScalarCount { vt: vt_code, count });
    }
    macro_rules! le {
        ($t:ty) => {
            <$t>::from_le_bytes(r.array()?)
        };
    }
    Ok(match vt_code {
        vt::EMPTY => Variant::Empty,
        vt::NULL => Variant::Null,
        vt::I2 => Variant::I2(le!(i16)),
        vt::I4 => Variant::I4(le!(i32)),
        vt::R4 => Variant::R4(le!(f32)),
        vt::R8 => Variant::R8(le!(f64)),
        vt::CY => Variant::Cy(le!(i64)),
        vt::DATE => Variant::Date(le!(f64)),
        vt::BSTR => Variant::Bstr(r.bstr()?),
        vt::ERROR => Variant::Error(le!(i32)),
        vt::BOOL => Variant::Bool(le!(i16) != 0),
        vt::UI1 => Variant::Ui1(le!(u8)),
        vt::UI2 => Variant::Ui2(le!(u16)),
        vt::UI4 => Variant::Ui4(le!(u32)),
        vt::I8 => Variant::I8(le!(i64)),
        vt::UI8 => Variant::Ui8(le!(u64)),
        other => return Err(VariantError::UnsupportedType(other)),
    })
}

fn decode_array(
    r: &mut Reader<'_>,
    base: u16,
    full: u16,
    count: u32,
    depth: usize,
) -> Result<Array, VariantError> {
    macro_rules! prim {
        ($variant:ident, $t:ty, $size:expr) => {{
            let n = r.fits(count, $size)?;
            let mut v = Vec::with_capacity(n);
            for _ in 0..n {
                v.push(<$t>::from_le_bytes(r.array()?));
            }
            Array::$variant(v)
        }};
    }
    Ok(match base {
        vt::I2 => prim!(I2, i16, 2),
        vt::I4 => prim!(I4, i32, 4),
        vt::R4 => prim!(R4, f32, 4),
        vt::R8 => prim!(R8, f64, 8),
        vt::CY => prim!(Cy, i64, 8),
        vt::DATE => prim!(Date, f64, 8),
        vt::ERROR => prim!(Error, i32, 4),
        vt::UI2 => prim!(Ui2, u16, 2),
        vt::UI4 => prim!(Ui4, u32, 4),
        vt::I8 => prim!(I8, i64, 8),
        vt::UI8 => prim!(Ui8, u64, 8),
        vt::UI1 => {
            let n = r.fits(count, 1)?;
            Array::Ui1(r.take(n)?.to_vec())
        }
        vt::BOOL => {
            let n = r.fits(count, 2)?;
            let mut v = Vec::with_capacity(n);
            for _ in 0..n {
                v.push(i16::from_le_bytes(r.array()?) != 0);
            }
            Array::Bool(v)
        }
        vt::BSTR => {
            let n = r.fits(count, 4)?;
            let mut v = Vec::with_capacity(n);
            for _ in 0..n {
                v.push(r.bstr()?);
            }
            Array::Bstr(v)
        }
        vt::VARIANT => {
            let n = r.fits(count, 6)?;
            let mut v = Vec::with_capacity(n);
            for _ in 0..n {
                v.push(decode_variant(r, depth + 1)?);
            }
            Array::Variant(v)
        }
        _ => return Err(VariantError::UnsupportedType(full)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(v: &Variant) -> String {
        let mut b = BytesMut::new();
        v.encode(&mut b);
        b.iter().map(|x| format!("{x:02x}")).collect()
    }

    #[test]
    fn worked_examples_of_the_spec_encode_exactly() {
        assert_eq!(
            hex(&Variant::bstr("Arm")),
            "08000100000006000000410072006d00"
        );
        assert_eq!(
            hex(&Variant::Array(Array::I4(vec![0, 0]))),
            "0320020000000000000000000000"
        );
        assert_eq!(hex(&Variant::Empty), "000001000000");
    }

    #[test]
    fn nested_variant_arrays_round_trip() {
        let v = Variant::Array(Array::Variant(vec![
            Variant::Array(Array::R8(vec![300.0, 0.0, 300.0, 180.0, 0.0, 180.0, -1.0])),
            Variant::bstr("P"),
            Variant::Array(Array::Variant(vec![Variant::I4(1), Variant::Empty])),
        ]));
        let mut b = BytesMut::new();
        v.encode(&mut b);
        assert_eq!(b.len(), v.encoded_len());
        let (back, used) = Variant::decode(&b).unwrap();
        assert_eq!(used, b.len());
        assert_eq!(back, v);
    }

    #[test]
    fn forged_counts_are_rejected_without_allocating() {
        // VT_R8|VT_ARRAY claiming 2^32-1 elements with 8 bytes of payload.
        let mut b = vec![0x05, 0x20, 0xff, 0xff, 0xff, 0xff];
        b.extend_from_slice(&[0; 8]);
        assert!(matches!(
            Variant::decode(&b),
            Err(VariantError::Truncated { .. })
        ));
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_stack_overflow() {
        let mut b = Vec::new();
        for _ in 0..10_000 {
            b.extend_from_slice(&[0x0c, 0x20, 1, 0, 0, 0]);
        }
        assert_eq!(Variant::decode(&b), Err(VariantError::TooDeep));
    }

    #[test]
    fn bad_strings_are_errors() {
        let odd = [0x08, 0, 1, 0, 0, 0, 3, 0, 0, 0, 0x41, 0, 0];
        assert!(matches!(
            Variant::decode(&odd),
            Err(VariantError::BadString { .. })
        ));
        let lone_surrogate = [0x08, 0, 1, 0, 0, 0, 2, 0, 0, 0, 0x00, 0xd8];
        assert!(matches!(
            Variant::decode(&lone_surrogate),
            Err(VariantError::BadString { .. })
        ));
    }
}
