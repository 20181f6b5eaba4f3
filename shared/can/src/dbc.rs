//! Loading a Vector DBC file into the project's [`SignalTable`].
//!
//! `can-dbc` parses the text; this module checks what the codec relies on
//! and turns it into [`MessageSpec`]s: classic CAN payloads (at most 8
//! bytes), integer signals of 1..=64 bits that fit their payload and do not
//! overlap, a finite non-zero factor, an ordered range, at most one
//! multiplexor switch per message. What the codec does not support (float
//! signals, extended or nested multiplexing, CAN FD lengths) is an error
//! naming the message and signal, never silently mis-decoded.

use std::path::{Path, PathBuf};

use can_dbc::{Dbc, MessageId, MultiplexIndicator, NumericValue};
use thiserror::Error;

use super::signal::{ByteOrder, MAX_SIGNALS, MessageSpec, Mux, SignalSpec, SignalTable};

/// Vector tools park signals that belong to no message here; it is not a frame.
const VECTOR_INDEPENDENT: &str = "VECTOR__INDEPENDENT_SIG_MSG";

#[derive(Debug, Error)]
pub enum DbcError {
    #[error("cannot read DBC file {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("DBC does not parse: {0}")]
    Parse(String),
    #[error("DBC message {message} (id {id:#x}): {problem}")]
    Message {
        message: String,
        id: u32,
        problem: String,
    },
    #[error("DBC message {message} signal {signal}: {problem}")]
    Signal {
        message: String,
        signal: String,
        problem: String,
    },
    #[error("DBC lacks message {message}, which the rig needs: {why}")]
    MissingMessage {
        message: &'static str,
        why: &'static str,
    },
    #[error("DBC message {message} lacks signal {signal}, which the rig needs")]
    MissingSignal {
        message: &'static str,
        signal: &'static str,
    },
    #[error("DBC message {message} signal {signal}: the rig needs {need}")]
    Unsuitable {
        message: String,
        signal: String,
        need: String,
    },
}

/// Reads and loads a DBC file. Vector tools write Windows-1252; a file that
/// is not UTF-8 is read as that.
pub fn load_file(path: &Path) -> Result<SignalTable, DbcError> {
    let bytes = std::fs::read(path).map_err(|source| DbcError::Read {
        path: path.to_owned(),
        source,
    })?;
    match std::str::from_utf8(&bytes) {
        Ok(text) => load_table(text),
        Err(_) => load_table(&can_dbc::decode_cp1252(&bytes).unwrap_or_default()),
    }
}

fn number(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

fn raw_id(id: MessageId) -> (u32, bool) {
    match id {
        MessageId::Standard(s) => (u32::from(s), false),
        MessageId::Extended(e) => (e & 0x1FFF_FFFF, true),
    }
}

/// Parses DBC text into a signal table.
pub fn load_table(text: &str) -> Result<SignalTable, DbcError> {
    let dbc = Dbc::try_from(text).map_err(|e| DbcError::Parse(e.to_string()))?;
    let mut messages: Vec<MessageSpec> = Vec::with_capacity(dbc.messages.len());
    for m in &dbc.messages {
        if m.name == VECTOR_INDEPENDENT {
            continue;
        }
        let (id, extended) = raw_id(m.id);
        let message_error = |problem: String| DbcError::Message {
            message: m.name.clone(),
            id,
            problem,
        };
        if (!extended && id > 0x7FF) || id > 0x1FFF_FFFF {
            return Err(message_error("identifier out of range".into()));
        }
        if m.size > 8 {
            return Err(message_error(format!(
                "{} bytes: only classic CAN payloads (0..=8 bytes) are supported",
                m.size
            )));
        }
        if m.signals.len() > MAX_SIGNALS {
            return Err(message_error(format!(
                "{} signals, more than {MAX_SIGNALS}",
                m.signals.len()
            )));
        }
        if let Some(other) = messages
            .iter()
            .find(|o| o.id == id && o.extended == extended)
        {
            return Err(message_error(format!(
                "identifier also used by {}",
                other.name
            )));
        }
        if messages.iter().any(|o| o.name == m.name) {
            return Err(message_error("name defined twice".into()));
        }
        if dbc.extended_multiplex.iter().any(|x| x.message_id == m.id) {
            return Err(message_error(
                "extended multiplexing (SG_MUL_VAL_) is not supported".into(),
            ));
        }
        let dlc = m.size as u8;
        let mut signals = Vec::with_capacity(m.signals.len());
        let mut multiplexor = None;
        for s in &m.signals {
            let signal_error = |problem: String| DbcError::Signal {
                message: m.name.clone(),
                signal: s.name.clone(),
                problem,
            };
            if signals.iter().any(|o: &SignalSpec| o.name == s.name) {
                return Err(signal_error("defined twice".into()));
            }
            if dbc.extended_value_type_for_signal(m.id, &s.name).is_some() {
                return Err(signal_error(
                    "float signals (SIG_VALTYPE_) are not supported".into(),
                ));
            }
            let mux = match s.multiplexer_indicator {
                MultiplexIndicator::Plain => Mux::Plain,
                MultiplexIndicator::Multiplexor => {
                    if multiplexor.is_some() {
                        return Err(signal_error("a second multiplexor switch".into()));
                    }
                    multiplexor = Some(signals.len());
                    Mux::Switch
                }
                MultiplexIndicator::MultiplexedSignal(v) => Mux::Selected(v),
                MultiplexIndicator::MultiplexorAndMultiplexedSignal(_) => {
                    return Err(signal_error(
                        "nested multiplexing (mNM) is not supported".into(),
                    ));
                }
            };
            let order = match s.byte_order {
                can_dbc::ByteOrder::LittleEndian => ByteOrder::LittleEndian,
                can_dbc::ByteOrder::BigEndian => ByteOrder::BigEndian,
            };
            let spec = SignalSpec::new(
                s.name.clone(),
                s.start_bit,
                s.size,
                order,
                s.value_type == can_dbc::ValueType::Signed,
                s.factor,
                s.offset,
                (number(&s.min), number(&s.max)),
                s.unit.clone(),
                mux,
                dlc,
            )
            .map_err(|e| signal_error(e.to_string()))?;
            signals.push(spec);
        }
        let spec = MessageSpec {
            name: m.name.clone(),
            id,
            extended,
            dlc,
            signals,
            multiplexor,
        };
        if let Err((i, e)) = spec.check_layout() {
            return Err(DbcError::Signal {
                message: spec.name.clone(),
                signal: spec.signals[i].name.clone(),
                problem: e.to_string(),
            });
        }
        messages.push(spec);
    }
    Ok(SignalTable::new(messages))
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n";

    fn load(body: &str) -> Result<SignalTable, DbcError> {
        load_table(&format!("{HEADER}{body}\n"))
    }

    #[test]
    fn a_small_dbc_loads_into_the_table() {
        let t = load(
            "BO_ 291 M: 4 A\n SG_ X : 0|16@1- (0.5,1) [-100|100] \"m\" B\n SG_ Y : 23|8@0+ (1,0) [0|255] \"\" B\n",
        )
        .expect("loads");
        let m = &t.messages()[0];
        assert_eq!((m.id, m.dlc, m.name.as_str()), (291, 4, "M"));
        assert_eq!(m.signals[0].factor, 0.5);
        assert!(m.signals[0].signed);
        assert_eq!(m.signals[1].byte_order, ByteOrder::BigEndian);
    }

    #[test]
    fn overlapping_signals_are_an_error_naming_both() {
        let err = load(
            "BO_ 1 M: 2 A\n SG_ X : 0|10@1+ (1,0) [0|0] \"\" B\n SG_ Y : 8|8@1+ (1,0) [0|0] \"\" B\n",
        )
        .expect_err("overlap");
        let text = err.to_string();
        assert!(
            text.contains("signal Y") && text.contains("overlaps signal X"),
            "{text}"
        );
    }

    #[test]
    fn a_signal_past_the_payload_is_an_error_naming_it() {
        let err = load("BO_ 1 M: 1 A\n SG_ X : 4|8@1+ (1,0) [0|0] \"\" B\n").expect_err("too long");
        assert!(err.to_string().contains("message M signal X"), "{err}");
    }

    #[test]
    fn can_fd_lengths_and_duplicate_ids_are_refused() {
        let err = load("BO_ 1 M: 12 A\n").expect_err("fd");
        assert!(err.to_string().contains("classic CAN"), "{err}");
        let err = load("BO_ 1 M: 1 A\n\nBO_ 1 N: 1 A\n").expect_err("dup");
        assert!(err.to_string().contains("also used by M"), "{err}");
    }

    #[test]
    fn garbage_is_a_parse_error() {
        assert!(matches!(
            load_table("BO_ nonsense"),
            Err(DbcError::Parse(_))
        ));
    }
}
