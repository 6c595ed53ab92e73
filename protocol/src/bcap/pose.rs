//! Robot_Move poses (spec §5.4): the string form `"@P P(x,y,z,rx,ry,rz,fig)"`
//! and the VARIANT form `[values, "P", "@P"]`, both to and from [`MovePose`].
//! Pure parsing; the simulator and the client share it.

use super::variant::{Array, Variant};

/// The pose types of PacScript (§5.4; I4 codes P=0, T=1, J=2, V=3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum PoseKind {
    P,
    T,
    J,
    V,
}

/// How the move ends (§5.4; I4 codes @P=−1, @E=−2, @0=0, @n=n).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// `@0`: stop at the commanded position.
    Stop,
    /// `@P`: pass motion.
    Pass,
    /// `@E`: stop and wait for encoder arrival.
    Encoder,
    /// `@n`: pass start n mm before the target.
    Before(i32),
}

/// A literal pose for Robot_Move.
#[derive(Debug, Clone, PartialEq)]
pub struct MovePose {
    /// P, T, J or V.
    pub kind: PoseKind,
    /// The numbers in PacScript order (P: X, Y, Z, RX, RY, RZ, FIG).
    pub values: Vec<f64>,
    /// How the move ends.
    pub pass: Pass,
}

/// A Robot_Move pose argument that is not a literal pose we understand.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unsupported Robot_Move pose: {0}")]
pub struct PoseError(pub String);

impl MovePose {
    /// A P-type pose with automatic figure (FIG −1).
    pub fn p(xyz_rxyz: [f64; 6], pass: Pass) -> Self {
        let mut values = xyz_rxyz.to_vec();
        values.push(-1.0);
        Self {
            kind: PoseKind::P,
            values,
            pass,
        }
    }

    /// The PacScript string, e.g. `"@E P(300,0,300,180,0,180,-1)"`.
    pub fn to_pac_string(&self) -> String {
        let nums: Vec<String> = self.values.iter().map(|v| format!("{v}")).collect();
        format!(
            "{} {}({})",
            pass_str(self.pass),
            kind_str(self.kind),
            nums.join(",")
        )
    }

    /// The VARIANT form with BSTR type and pass (as DENSO's samples send it).
    pub fn to_variant(&self) -> Variant {
        Variant::Array(Array::Variant(vec![
            Variant::Array(Array::R8(self.values.clone())),
            Variant::bstr(kind_str(self.kind)),
            Variant::bstr(pass_str(self.pass)),
        ]))
    }

    /// Reads either form. Variable references (`"P1"`, `[2,"P","@0"]`) are
    /// not literal poses and are reported as errors.
    pub fn from_variant(v: &Variant) -> Result<Self, PoseError> {
        match v {
            Variant::Bstr(s) => Self::parse(s),
            Variant::Array(Array::Variant(items)) if items.len() >= 3 => {
                let values = match &items[0] {
                    Variant::Array(a) => a.as_f64_vec(),
                    _ => None,
                }
                .ok_or_else(|| PoseError("pose values are not a numeric array".into()))?;
                let kind = match &items[1] {
                    Variant::Bstr(s) => parse_kind(s),
                    other => match other.as_i64() {
                        Some(0) => Some(PoseKind::P),
                        Some(1) => Some(PoseKind::T),
                        Some(2) => Some(PoseKind::J),
                        Some(3) => Some(PoseKind::V),
                        _ => None,
                    },
                }
                .ok_or_else(|| PoseError(format!("unknown pose type {}", items[1])))?;
                let pass = match &items[2] {
                    Variant::Bstr(s) => parse_pass(s),
                    other => other.as_i64().and_then(|n| match n {
                        -1 => Some(Pass::Pass),
                        -2 => Some(Pass::Encoder),
                        0 => Some(Pass::Stop),
                        n if n > 0 => i32::try_from(n).ok().map(Pass::Before),
                        _ => None,
                    }),
                }
                .ok_or_else(|| PoseError(format!("unknown pass {}", items[2])))?;
                Ok(Self { kind, values, pass })
            }
            other => Err(PoseError(format!(
                "pose of VARIANT type 0x{:04x}",
                other.vt()
            ))),
        }
    }

    /// Parses `"[@pass] K(n,…)"`; the pass defaults to `@0`.
    pub fn parse(s: &str) -> Result<Self, PoseError> {
        let s = s.trim();
        let (pass, rest) = match s.strip_prefix('@') {
            Some(_) => {
                let (p, rest) = s.split_once(char::is_whitespace).ok_or_else(|| {
                    PoseError(format!("{s:?}: a pass must be followed by a pose"))
                })?;
                (
                    parse_pass(p).ok_or_else(|| PoseError(format!("unknown pass {p:?}")))?,
                    rest.trim(),
                )
            }
            None => (Pass::Stop, s),
        };
        let open = rest
            .find('(')
            .ok_or_else(|| PoseError(format!("{rest:?} is not a literal pose")))?;
        let kind = parse_kind(rest[..open].trim())
            .ok_or_else(|| PoseError(format!("unknown pose type in {rest:?}")))?;
        let inner = rest[open + 1..]
            .strip_suffix(')')
            .ok_or_else(|| PoseError(format!("{rest:?}: missing ')'")))?;
        let values = inner
            .split(',')
            .map(|n| n.trim().parse::<f64>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| PoseError(format!("{inner:?}: not a list of numbers")))?;
        Ok(Self { kind, values, pass })
    }
}

fn kind_str(k: PoseKind) -> &'static str {
    match k {
        PoseKind::P => "P",
        PoseKind::T => "T",
        PoseKind::J => "J",
        PoseKind::V => "V",
    }
}

fn parse_kind(s: &str) -> Option<PoseKind> {
    match s.trim().to_ascii_uppercase().as_str() {
        "P" => Some(PoseKind::P),
        "T" => Some(PoseKind::T),
        "J" => Some(PoseKind::J),
        "V" => Some(PoseKind::V),
        _ => None,
    }
}

fn pass_str(p: Pass) -> String {
    match p {
        Pass::Stop => "@0".into(),
        Pass::Pass => "@P".into(),
        Pass::Encoder => "@E".into(),
        Pass::Before(n) => format!("@{n}"),
    }
}

fn parse_pass(s: &str) -> Option<Pass> {
    let t = s.trim().strip_prefix('@')?;
    match t.to_ascii_uppercase().as_str() {
        "P" => Some(Pass::Pass),
        "E" => Some(Pass::Encoder),
        "0" => Some(Pass::Stop),
        n => n.parse::<i32>().ok().filter(|&n| n > 0).map(Pass::Before),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn string_and_variant_forms_agree() {
        let s = MovePose::parse("@P P(300,0,300,180,0,180,-1)").unwrap();
        assert_eq!(
            s,
            MovePose::p([300.0, 0.0, 300.0, 180.0, 0.0, 180.0], Pass::Pass)
        );
        assert_eq!(s.to_pac_string(), "@P P(300,0,300,180,0,180,-1)");
        assert_eq!(MovePose::from_variant(&s.to_variant()).unwrap(), s);
        assert_eq!(
            MovePose::parse("J(0,0,90,0,90,0)").unwrap().pass,
            Pass::Stop
        );
        assert!(MovePose::parse("P1").is_err());
        assert!(MovePose::parse("@Q P(1)").is_err());
    }
}
