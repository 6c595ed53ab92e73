//! Property tests of the codec: encode→decode round trip, a stream split at
//! every position, and arbitrary or mutated bytes never panic.
//! `PROPTEST_CASES=1000000 cargo test -p tabletcal-protocol props` runs the
//! big campaign; the committed default is small enough for CI.

use bytes::BytesMut;
use proptest::prelude::*;

use super::{Array, Packet, Request, Response, Variant, packet};

fn arb_string() -> impl Strategy<Value = String> {
    proptest::string::string_regex("[a-zA-Z0-9 @(),.=\\-äö漢😀]{0,12}").unwrap()
}

fn arb_scalar() -> impl Strategy<Value = Variant> {
    prop_oneof![
        Just(Variant::Empty),
        Just(Variant::Null),
        any::<i16>().prop_map(Variant::I2),
        any::<i32>().prop_map(Variant::I4),
        any::<f32>().prop_map(Variant::R4),
        any::<f64>().prop_map(Variant::R8),
        any::<i64>().prop_map(Variant::Cy),
        any::<f64>().prop_map(Variant::Date),
        arb_string().prop_map(Variant::Bstr),
        any::<i32>().prop_map(Variant::Error),
        any::<bool>().prop_map(Variant::Bool),
        any::<u8>().prop_map(Variant::Ui1),
        any::<u16>().prop_map(Variant::Ui2),
        any::<u32>().prop_map(Variant::Ui4),
        any::<i64>().prop_map(Variant::I8),
        any::<u64>().prop_map(Variant::Ui8),
    ]
}

fn arb_array() -> impl Strategy<Value = Array> {
    let n = 0..8usize;
    prop_oneof![
        proptest::collection::vec(any::<i16>(), n.clone()).prop_map(Array::I2),
        proptest::collection::vec(any::<i32>(), n.clone()).prop_map(Array::I4),
        proptest::collection::vec(any::<f32>(), n.clone()).prop_map(Array::R4),
        proptest::collection::vec(any::<f64>(), n.clone()).prop_map(Array::R8),
        proptest::collection::vec(any::<i64>(), n.clone()).prop_map(Array::Cy),
        proptest::collection::vec(arb_string(), n.clone()).prop_map(Array::Bstr),
        proptest::collection::vec(any::<bool>(), n.clone()).prop_map(Array::Bool),
        proptest::collection::vec(any::<u8>(), n.clone()).prop_map(Array::Ui1),
        proptest::collection::vec(any::<u32>(), n.clone()).prop_map(Array::Ui4),
        proptest::collection::vec(any::<u64>(), n).prop_map(Array::Ui8),
    ]
}

pub(crate) fn arb_variant() -> impl Strategy<Value = Variant> {
    let leaf = prop_oneof![arb_scalar(), arb_array().prop_map(Variant::Array)];
    leaf.prop_recursive(3, 24, 5, |inner| {
        proptest::collection::vec(inner, 0..5).prop_map(|v| Variant::Array(Array::Variant(v)))
    })
}

fn arb_packet() -> impl Strategy<Value = Packet> {
    (
        any::<u16>(),
        any::<i32>(),
        proptest::collection::vec(arb_variant(), 0..4),
    )
        .prop_map(|(serial, code, args)| Packet {
            serial,
            reserved: 0,
            code,
            args,
        })
}

fn bytes_of(p: &Packet) -> Vec<u8> {
    p.to_bytes().to_vec()
}

proptest! {
    // Compared by bytes, so NaN payloads count as equal when they re-encode
    // identically (they do: the codec copies the bits).
    #[test]
    fn encode_then_decode_round_trips(p in arb_packet()) {
        let bytes = bytes_of(&p);
        prop_assert_eq!(bytes.len(), p.encoded_len());
        let mut buf = BytesMut::from(bytes.as_slice());
        let back = packet::decode(&mut buf).unwrap().unwrap();
        prop_assert!(buf.is_empty());
        prop_assert_eq!(&bytes_of(&back), &bytes);
        // The typed layers keep the bytes too.
        let typed = Request::from_packet(&back);
        if let Ok(req) = typed {
            // Typed requests normalise handle types and empty strings, so only
            // check they re-encode to a decodable packet with the same code.
            let again = req.to_packet(back.serial);
            prop_assert_eq!(again.code, back.code);
        }
        if back.args.len() <= 1 {
            let r = Response::from_packet(back.clone()).unwrap();
            prop_assert_eq!(&bytes_of(&r.to_packet()), &bytes);
        }
    }

    #[test]
    fn a_stream_split_anywhere_decodes_to_the_same_packets(
        ps in proptest::collection::vec(arb_packet(), 1..4),
        cuts in proptest::collection::vec(any::<prop::sample::Index>(), 0..6),
    ) {
        let stream: Vec<u8> = ps.iter().flat_map(bytes_of).collect();
        let mut points: Vec<usize> = cuts.iter().map(|i| i.index(stream.len() + 1)).collect();
        points.push(stream.len());
        points.sort_unstable();
        let mut buf = BytesMut::new();
        let mut got = Vec::new();
        let mut at = 0;
        for p in points {
            buf.extend_from_slice(&stream[at..p]);
            at = p;
            while let Some(pkt) = packet::decode(&mut buf).unwrap() {
                got.push(bytes_of(&pkt));
            }
        }
        prop_assert!(buf.is_empty());
        prop_assert_eq!(got, ps.iter().map(bytes_of).collect::<Vec<_>>());
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let mut buf = BytesMut::from(bytes.as_slice());
        while let Ok(Some(p)) = packet::decode(&mut buf) {
            let _ = Request::from_packet(&p);
        }
        let _ = Variant::decode(&bytes);
    }

    #[test]
    fn mutated_packets_never_panic(
        p in arb_packet(),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        truncate in any::<prop::sample::Index>(),
    ) {
        let mut bytes = bytes_of(&p);
        for (i, b) in flips {
            let i = i.index(bytes.len());
            bytes[i] = b;
        }
        let keep = truncate.index(bytes.len() + 1);
        for slice in [&bytes[..], &bytes[..keep]] {
            let mut buf = BytesMut::from(slice);
            if let Ok(Some(p)) = packet::decode(&mut buf) {
                let _ = Request::from_packet(&p);
                let _ = Response::from_packet(p);
            }
        }
    }
}

/// Every split of one fixed stream, exhaustively (not sampled).
#[test]
fn a_fixed_stream_split_at_every_position_decodes_identically() {
    let ps = [
        Request::ServiceStart {
            option: ",WDT=400".into(),
        }
        .to_packet(1),
        Response::ok(
            2,
            Some(Variant::Array(Array::R8(vec![
                350.0, 0.0, 400.0, 180.0, 0.0, 180.0, 5.0,
            ]))),
        )
        .to_packet(),
        Response::executing(3).to_packet(),
    ];
    let stream: Vec<u8> = ps.iter().flat_map(bytes_of).collect();
    for cut in 0..=stream.len() {
        let mut buf = BytesMut::new();
        let mut got = Vec::new();
        for part in [&stream[..cut], &stream[cut..]] {
            buf.extend_from_slice(part);
            while let Some(p) = packet::decode(&mut buf).unwrap() {
                got.push(p);
            }
        }
        assert_eq!(got.len(), 3, "cut at {cut}");
        assert_eq!(got.iter().flat_map(bytes_of).collect::<Vec<_>>(), stream);
    }
}

/// The 56 captured packets, as bytes (parsed once).
fn captured() -> &'static [Vec<u8>] {
    static CAPTURED: std::sync::OnceLock<Vec<Vec<u8>>> = std::sync::OnceLock::new();
    CAPTURED.get_or_init(parse_captured)
}

fn parse_captured() -> Vec<Vec<u8>> {
    let all: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(include_str!("../../../fixtures/bcap/packets.json"))
            .expect("fixture JSON");
    all.values()
        .map(|v| {
            let h = v["hex"].as_str().expect("hex");
            (0..h.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&h[i..i + 2], 16).expect("hex digit"))
                .collect()
        })
        .collect()
}

proptest! {
    // Real packets with bytes overwritten, inserted or removed: the decoder
    // and the typed layer must answer, never panic.
    #[test]
    fn mutated_captured_packets_never_panic(
        which in any::<prop::sample::Index>(),
        edits in proptest::collection::vec((0u8..3, any::<prop::sample::Index>(), any::<u8>()), 1..5),
    ) {
        let all = captured();
        let mut bytes = all[which.index(all.len())].clone();
        for (kind, at, b) in edits {
            let i = at.index(bytes.len() + 1);
            match kind {
                0 if i < bytes.len() => bytes[i] = b,
                1 => bytes.insert(i, b),
                _ if i < bytes.len() => { bytes.remove(i); }
                _ => {}
            }
        }
        let mut buf = BytesMut::from(bytes.as_slice());
        while let Ok(Some(p)) = packet::decode(&mut buf) {
            if let Ok(Request::RobotMove { pose, .. }) = Request::from_packet(&p) {
                let _ = super::MovePose::from_variant(&pose);
            }
            let _ = Response::from_packet(p);
        }
    }
}
