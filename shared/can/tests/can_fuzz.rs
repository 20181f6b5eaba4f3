//! Property tests (proptest) of the CAN decoding and DBC loading: no input
//! panics. Case counts: 20 000 frames through the rig decoder, 20 000
//! random signal layouts through insert/extract, 2 000 mutated copies of
//! `config/rig.dbc` and 2 000 arbitrary texts through the loader.

use proptest::prelude::*;
use rig_can::signal::{ByteOrder, Mux, SignalSpec};
use rig_can::{CanFrame, FrameKind, RigCanMap, dbc};

const RIG_DBC: &str = include_str!("../../../config/rig.dbc");

/// Parsed once: the property is about decoding, not loading.
fn rig_map() -> &'static RigCanMap {
    static MAP: std::sync::OnceLock<RigCanMap> = std::sync::OnceLock::new();
    MAP.get_or_init(|| RigCanMap::from_dbc_str(RIG_DBC).expect("rig.dbc loads"))
}

fn frame_strategy() -> impl Strategy<Value = CanFrame> {
    (
        prop_oneof![
            0u32..0x800,
            0u32..0x2000_0000,
            Just(0x181u32),
            Just(0x203u32)
        ],
        any::<bool>(),
        prop_oneof![
            8 => Just(FrameKind::Data),
            1 => Just(FrameKind::Remote),
            1 => Just(FrameKind::Error)
        ],
        0u8..=15,
        any::<[u8; 8]>(),
    )
        .prop_map(|(id, extended, kind, dlc, data)| CanFrame {
            id,
            extended,
            kind,
            dlc,
            data,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn no_frame_makes_the_rig_decoder_panic(frame in frame_strategy()) {
        let map = rig_map();
        match map.decode(&frame) {
            Ok(_) => {}
            Err(fault) => {
                // Every fault can be described without panicking either.
                let _ = map.describe(&fault);
            }
        }
        let _ = map.table().decode(&frame);
    }

    #[test]
    fn any_valid_layout_extracts_what_it_inserted(
        start in 0u64..64,
        length in 1u64..=64,
        big_endian in any::<bool>(),
        signed in any::<bool>(),
        raw in any::<u64>(),
        background in any::<[u8; 8]>(),
    ) {
        let order = if big_endian { ByteOrder::BigEndian } else { ByteOrder::LittleEndian };
        let Ok(spec) = SignalSpec::new(
            "s", start, length, order, signed, 1.0, 0.0, (0.0, 0.0), "", Mux::Plain, 8,
        ) else {
            return Ok(());
        };
        let mut data = background;
        spec.insert(&mut data, raw);
        let mask = if length == 64 { u64::MAX } else { (1u64 << length) - 1 };
        prop_assert_eq!(spec.extract(&data), raw & mask);
        // The bits outside the signal are untouched.
        let outside = !spec.occupied_bits();
        prop_assert_eq!(
            u64::from_le_bytes(data) & outside,
            u64::from_le_bytes(background) & outside
        );
    }
}

/// Mutations of the rig's DBC: cut a span, insert junk, duplicate a line,
/// replace a digit, truncate.
#[derive(Debug, Clone)]
enum Mutation {
    Cut(usize, usize),
    Insert(usize, String),
    DuplicateLine(usize),
    Digit(usize, char),
    Truncate(usize),
}

fn apply(text: &str, mutations: &[Mutation]) -> String {
    let mut bytes: Vec<u8> = text.as_bytes().to_vec();
    for m in mutations {
        let n = bytes.len().max(1);
        match m {
            Mutation::Cut(at, len) => {
                let a = at % n;
                let b = (a + len % 64).min(bytes.len());
                bytes.drain(a.min(bytes.len())..b);
            }
            Mutation::Insert(at, junk) => {
                let a = (at % n).min(bytes.len());
                bytes.splice(a..a, junk.bytes());
            }
            Mutation::DuplicateLine(at) => {
                let a = (at % n).min(bytes.len());
                let start = bytes[..a]
                    .iter()
                    .rposition(|b| *b == b'\n')
                    .map_or(0, |p| p + 1);
                let end = bytes[a..]
                    .iter()
                    .position(|b| *b == b'\n')
                    .map_or(bytes.len(), |p| a + p + 1);
                let line = bytes[start..end].to_vec();
                bytes.splice(end..end, line);
            }
            Mutation::Digit(at, d) => {
                let digits: Vec<usize> = bytes
                    .iter()
                    .enumerate()
                    .filter(|(_, b)| b.is_ascii_digit())
                    .map(|(i, _)| i)
                    .collect();
                if !digits.is_empty() {
                    let i = digits[at % digits.len()];
                    bytes[i] = *d as u8;
                }
            }
            Mutation::Truncate(at) => bytes.truncate(at % n),
        }
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<usize>()).prop_map(|(a, l)| Mutation::Cut(a, l)),
        (any::<usize>(), "[ -~\n|@:;\"]{0,12}").prop_map(|(a, s)| Mutation::Insert(a, s)),
        any::<usize>().prop_map(Mutation::DuplicateLine),
        (any::<usize>(), prop::char::range('0', '9')).prop_map(|(a, d)| Mutation::Digit(a, d)),
        any::<usize>().prop_map(Mutation::Truncate),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    #[test]
    fn no_mutated_rig_dbc_makes_loading_panic(mutations in prop::collection::vec(mutation(), 1..6)) {
        let text = apply(RIG_DBC, &mutations);
        if let Ok(table) = dbc::load_table(&text) {
            let _ = RigCanMap::from_table(table);
        }
    }

    #[test]
    fn no_arbitrary_text_makes_loading_panic(text in "(BO_ |SG_ |CM_ |VAL_ |BU_: |[ -~\n]){0,80}") {
        if let Ok(table) = dbc::load_table(&text) {
            let _ = RigCanMap::from_table(table);
        }
    }
}
