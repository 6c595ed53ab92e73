//! Golden tests: every packet captured from DENSO's official Python client (and
//! the replies it accepted) decodes to the documented fields and re-encodes to
//! the same bytes, through both the framing and the typed layer.

use bytes::BytesMut;
use serde_json::{Value, json};

use super::{Array, HResult, Packet, Request, Response, Variant, packet};

const PACKETS: &str = include_str!("../../../fixtures/bcap/packets.json");

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("fixture hex"))
        .collect()
}

/// The fixture's `{vt, value}` notation for one VARIANT.
fn documented(v: &Variant) -> Value {
    let value = match v {
        Variant::Empty | Variant::Null => Value::Null,
        Variant::I2(x) => json!(x),
        Variant::I4(x) | Variant::Error(x) => json!(x),
        Variant::R4(x) => json!(f64::from(*x)),
        Variant::R8(x) | Variant::Date(x) => json!(x),
        Variant::Cy(x) | Variant::I8(x) => json!(x),
        Variant::Bstr(s) => json!(s),
        Variant::Bool(b) => json!(if *b { -1 } else { 0 }),
        Variant::Ui1(x) => json!(x),
        Variant::Ui2(x) => json!(x),
        Variant::Ui4(x) => json!(x),
        Variant::Ui8(x) => json!(x),
        Variant::Array(a) => match a {
            Array::Variant(items) => Value::Array(items.iter().map(documented).collect()),
            other => other
                .as_f64_vec()
                .map(|nums| match other {
                    Array::R4(_) | Array::R8(_) | Array::Date(_) => json!(nums),
                    _ => json!(nums.iter().map(|&n| n as i64).collect::<Vec<_>>()),
                })
                .unwrap_or_else(|| match other {
                    Array::Bstr(s) => json!(s),
                    _ => unreachable!("every non-string array is numeric"),
                }),
        },
    };
    json!({ "vt": format!("0x{:04x}", v.vt()), "value": value })
}

#[test]
fn every_fixture_packet_decodes_to_its_documented_fields_and_reencodes_exactly() {
    let fixtures: serde_json::Map<String, Value> = serde_json::from_str(PACKETS).unwrap();
    assert_eq!(fixtures.len(), 56);
    for (name, f) in &fixtures {
        let bytes = unhex(f["hex"].as_str().unwrap());
        assert_eq!(bytes.len() as u64, f["length"].as_u64().unwrap(), "{name}");
        let mut buf = BytesMut::from(bytes.as_slice());
        let p: Packet = packet::decode(&mut buf)
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .unwrap_or_else(|| panic!("{name}: incomplete"));
        assert!(buf.is_empty(), "{name}: bytes left over");
        assert_eq!(u64::from(p.serial), f["serial"].as_u64().unwrap(), "{name}");
        assert_eq!(p.reserved, 0, "{name}");
        let args: Vec<Value> = p.args.iter().map(documented).collect();
        assert_eq!(Value::Array(args), f["decoded_args"], "{name}");
        assert_eq!(p.to_bytes().as_ref(), bytes.as_slice(), "{name}: re-encode");

        if let Some(id) = f.get("function_id") {
            assert_eq!(i64::from(p.code), id.as_i64().unwrap(), "{name}");
            let typed = Request::from_packet(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(!matches!(typed, Request::Other { .. }), "{name}: not typed");
            let again = typed.to_packet(p.serial).to_bytes();
            assert_eq!(again.as_ref(), bytes.as_slice(), "{name}: typed re-encode");
        } else {
            let hr = f["hresult"].as_str().unwrap();
            let hr = u32::from_str_radix(hr.trim_start_matches("0x"), 16).unwrap();
            let r = Response::from_packet(p.clone()).unwrap();
            assert_eq!(r.hresult, HResult(hr as i32), "{name}");
            assert_eq!(
                r.to_packet().to_bytes().as_ref(),
                bytes.as_slice(),
                "{name}"
            );
        }
    }
}

#[test]
fn the_error_reply_is_e_invalidarg_as_the_python_client_reported() {
    let fixtures: Value = serde_json::from_str(PACKETS).unwrap();
    let bytes = unhex(
        fixtures["Parse_error_reply_Robot_Move_reply"]["hex"]
            .as_str()
            .unwrap(),
    );
    let p = packet::decode(&mut BytesMut::from(bytes.as_slice()))
        .unwrap()
        .unwrap();
    let r = Response::from_packet(p).unwrap();
    assert_eq!(r.hresult.0, -2147024809);
    assert_eq!(r.hresult.name(), Some("E_INVALIDARG"));
}

#[test]
fn the_captured_poses_read_as_the_same_literal_pose() {
    use super::{MovePose, Pass, PoseKind};
    let fixtures: Value = serde_json::from_str(PACKETS).unwrap();
    let pose_of = |name: &str| {
        let bytes = unhex(fixtures[name]["hex"].as_str().unwrap());
        let p = packet::decode(&mut BytesMut::from(bytes.as_slice()))
            .unwrap()
            .unwrap();
        match Request::from_packet(&p).unwrap() {
            Request::RobotMove { pose, .. } => MovePose::from_variant(&pose).unwrap(),
            other => panic!("{other:?}"),
        }
    };
    let s = pose_of("Robot_Move");
    let v = pose_of("Robot_Move_VariantPose");
    assert_eq!(s.kind, PoseKind::P);
    assert_eq!(s.values, vec![300.0, 0.0, 300.0, 180.0, 0.0, 180.0, -1.0]);
    assert_eq!(s.pass, Pass::Pass);
    assert_eq!(v.values, s.values);
}
