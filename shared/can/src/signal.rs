//! The project's own signal table and codec: what a DBC says about each
//! message and signal, and the bit-level encode and decode of classic CAN
//! payloads, Intel (little-endian) and Motorola (big-endian) byte order.
//!
//! Bit numbering is the DBC one: bit `i` is bit `i % 8` (LSB 0) of byte
//! `i / 8`. An Intel signal's start bit is its least significant bit and it
//! grows towards higher bits; a Motorola signal's start bit is its most
//! significant bit and it grows towards the LSB of the next byte (the
//! "sawtooth"). Values are `raw * factor + offset`; raw is rounded to the
//! nearest integer on encode (half away from zero).
//!
//! Nothing here allocates per frame: the table is built once at load, and
//! decode and encode work on `[u8; 8]`.

use thiserror::Error;

use super::CanFrame;

/// Most signals one message may have (64 one-bit signals fill a frame).
pub const MAX_SIGNALS: usize = 64;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// Intel: start bit is the LSB.
    LittleEndian,
    /// Motorola: start bit is the MSB (DBC sawtooth numbering).
    BigEndian,
}

/// Where a signal sits in a multiplexed message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mux {
    /// Always present.
    Plain,
    /// The message's multiplexor switch.
    Switch,
    /// Present when the switch has this raw value.
    Selected(u64),
}

/// One signal, as the DBC defines it.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSpec {
    pub name: String,
    pub start_bit: u16,
    /// 1..=64 bits.
    pub length: u8,
    pub byte_order: ByteOrder,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    /// Physical range; `min == max == 0` means none was given (DBC convention).
    pub min: f64,
    pub max: f64,
    pub unit: String,
    pub mux: Mux,
    /// Right shift of the 64-bit payload word (little-endian word for Intel,
    /// big-endian word for Motorola) that brings the signal's LSB to bit 0.
    shift: u8,
}

/// One message, as the DBC defines it.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageSpec {
    pub name: String,
    /// 11- or 29-bit identifier, without flags.
    pub id: u32,
    pub extended: bool,
    /// The payload length every frame of this message must have.
    pub dlc: u8,
    pub signals: Vec<SignalSpec>,
    /// Index of the multiplexor switch in `signals`.
    pub multiplexor: Option<usize>,
}

/// Every message of a DBC, ready to decode and encode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SignalTable {
    messages: Vec<MessageSpec>,
}

/// What is wrong with a signal definition (found at load time).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LayoutError {
    #[error("length {0} bits is outside 1..=64")]
    Length(u64),
    #[error("start bit {start} with length {length} does not fit a {dlc}-byte payload ({order:?})")]
    Placement {
        start: u64,
        length: u64,
        dlc: u8,
        order: ByteOrder,
    },
    #[error("factor {0} must be finite and non-zero")]
    Factor(f64),
    #[error("offset {0} must be finite")]
    Offset(f64),
    #[error("range [{min}, {max}] is not a finite, ordered range")]
    Range { min: f64, max: f64 },
    #[error("overlaps signal {0}")]
    Overlap(String),
    #[error("multiplexed signal in a message without a multiplexor switch")]
    NoSwitch,
}

/// Why a value could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum EncodeError {
    #[error("value {value} is not finite")]
    NotFinite { value: f64 },
    #[error("value {value} is outside the signal's range [{min}, {max}]")]
    OutOfRange { value: f64, min: f64, max: f64 },
    #[error("value {value} does not fit the signal's {length} raw bits")]
    RawOverflow { value: f64, length: u8 },
    #[error("no value given for signal #{signal}")]
    Missing { signal: usize },
    #[error("signal #{signal} is not selected by the multiplexor value")]
    NotSelected { signal: usize },
    #[error("message #{message} does not exist")]
    NoMessage { message: usize },
}

/// Why a payload did not decode.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DecodeError {
    #[error("payload of {got} bytes where {expected} are defined")]
    WrongDlc { expected: u8, got: u8 },
    #[error("signal #{signal} = {value} is outside its range")]
    OutOfRange { signal: usize, value: f64 },
    #[error("multiplexor value {raw} selects no signal")]
    UnknownMux { raw: u64 },
}

fn mask(length: u8) -> u64 {
    if length >= 64 {
        u64::MAX
    } else {
        (1u64 << length) - 1
    }
}

impl SignalSpec {
    /// A signal checked against a payload of `dlc` bytes.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        name: impl Into<String>,
        start_bit: u64,
        length: u64,
        byte_order: ByteOrder,
        signed: bool,
        factor: f64,
        offset: f64,
        range: (f64, f64),
        unit: impl Into<String>,
        mux: Mux,
        dlc: u8,
    ) -> Result<Self, LayoutError> {
        if !(1..=64).contains(&length) {
            return Err(LayoutError::Length(length));
        }
        let placement = LayoutError::Placement {
            start: start_bit,
            length,
            dlc,
            order: byte_order,
        };
        let payload_bits = u64::from(dlc) * 8;
        if start_bit >= 64 {
            return Err(placement);
        }
        let shift = match byte_order {
            ByteOrder::LittleEndian => {
                if start_bit + length > payload_bits {
                    return Err(placement);
                }
                start_bit
            }
            ByteOrder::BigEndian => {
                // Position of the MSB counted from the payload's first bit
                // sent (bit 7 of byte 0), then the LSB follows length-1 later.
                let msb = (start_bit / 8) * 8 + (7 - start_bit % 8);
                if msb + length > payload_bits {
                    return Err(placement);
                }
                64 - msb - length
            }
        };
        if !factor.is_finite() || factor == 0.0 {
            return Err(LayoutError::Factor(factor));
        }
        if !offset.is_finite() {
            return Err(LayoutError::Offset(offset));
        }
        let (min, max) = range;
        if !(min.is_finite() && max.is_finite() && min <= max) {
            return Err(LayoutError::Range { min, max });
        }
        Ok(SignalSpec {
            name: name.into(),
            start_bit: start_bit as u16,
            length: length as u8,
            byte_order,
            signed,
            factor,
            offset,
            min,
            max,
            unit: unit.into(),
            mux,
            shift: shift as u8,
        })
    }

    /// Whether a range was given (`[0|0]` means none).
    pub fn has_range(&self) -> bool {
        !(self.min == 0.0 && self.max == 0.0)
    }

    /// One least significant bit, in physical units.
    pub fn lsb(&self) -> f64 {
        self.factor.abs()
    }

    /// The payload bits this signal occupies, as a mask of the 64-bit
    /// little-endian payload word (for overlap checks).
    pub fn occupied_bits(&self) -> u64 {
        let m = mask(self.length) << self.shift;
        match self.byte_order {
            ByteOrder::LittleEndian => m,
            // Bit p of the big-endian word is bit (63 - p) from the start:
            // byte-swapping maps it onto the little-endian word.
            ByteOrder::BigEndian => m.swap_bytes(),
        }
    }

    /// The raw bits, unsigned, from an 8-byte payload.
    pub fn extract(&self, data: &[u8; 8]) -> u64 {
        let word = match self.byte_order {
            ByteOrder::LittleEndian => u64::from_le_bytes(*data),
            ByteOrder::BigEndian => u64::from_be_bytes(*data),
        };
        (word >> self.shift) & mask(self.length)
    }

    /// Writes raw bits (truncated to the length) into an 8-byte payload.
    pub fn insert(&self, data: &mut [u8; 8], raw: u64) {
        let m = mask(self.length) << self.shift;
        let bits = (raw << self.shift) & m;
        match self.byte_order {
            ByteOrder::LittleEndian => {
                let word = (u64::from_le_bytes(*data) & !m) | bits;
                *data = word.to_le_bytes();
            }
            ByteOrder::BigEndian => {
                let word = (u64::from_be_bytes(*data) & !m) | bits;
                *data = word.to_be_bytes();
            }
        }
    }

    /// The raw value as a number: sign-extended when the signal is signed.
    pub fn raw_number(&self, raw: u64) -> f64 {
        if self.signed && self.length < 64 && raw & (1u64 << (self.length - 1)) != 0 {
            (raw | !mask(self.length)) as i64 as f64
        } else if self.signed {
            raw as i64 as f64
        } else {
            raw as f64
        }
    }

    /// The physical value in an 8-byte payload, unchecked.
    pub fn value(&self, data: &[u8; 8]) -> f64 {
        self.raw_number(self.extract(data)) * self.factor + self.offset
    }

    /// Whether a decoded value lies in the range, with half an LSB of slack
    /// for the rounding of `raw * factor + offset`.
    pub fn in_range(&self, value: f64) -> bool {
        if !self.has_range() {
            return true;
        }
        let slack = 0.5 * self.lsb();
        value >= self.min - slack && value <= self.max + slack
    }

    /// The raw bits for a physical value: rounded, range- and width-checked.
    pub fn raw_for(&self, value: f64) -> Result<u64, EncodeError> {
        if !value.is_finite() {
            return Err(EncodeError::NotFinite { value });
        }
        if self.has_range() && (value < self.min || value > self.max) {
            // The range is exact on encode; a half-LSB slack only absorbs
            // the arithmetic of decoding.
            let slack = 1e-9 * self.lsb();
            if value < self.min - slack || value > self.max + slack {
                return Err(EncodeError::OutOfRange {
                    value,
                    min: self.min,
                    max: self.max,
                });
            }
        }
        let raw = ((value - self.offset) / self.factor).round();
        let overflow = EncodeError::RawOverflow {
            value,
            length: self.length,
        };
        let half = 2f64.powi(i32::from(self.length) - 1);
        if self.signed {
            if raw < -half || raw >= half {
                return Err(overflow);
            }
            Ok((raw as i64) as u64 & mask(self.length))
        } else {
            if raw < 0.0 || raw >= 2.0 * half {
                return Err(overflow);
            }
            Ok(raw as u64)
        }
    }

    /// Encodes a physical value into an 8-byte payload.
    pub fn encode_into(&self, data: &mut [u8; 8], value: f64) -> Result<(), EncodeError> {
        let raw = self.raw_for(value)?;
        self.insert(data, raw);
        Ok(())
    }
}

/// The decoded signals of one frame: `(signal index, value)` pairs, in
/// the message's signal order, without the signals the multiplexor left out.
#[derive(Debug, Clone, Copy)]
pub struct Decoded {
    pub message: usize,
    len: usize,
    values: [(u16, f64); MAX_SIGNALS],
}

impl Decoded {
    pub fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.values[..self.len]
            .iter()
            .map(|&(i, v)| (usize::from(i), v))
    }

    pub fn get(&self, signal: usize) -> Option<f64> {
        self.iter().find(|&(i, _)| i == signal).map(|(_, v)| v)
    }
}

impl MessageSpec {
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.name == name)
    }

    /// Whether signal `index` is present for the multiplexor's raw value.
    fn selected(&self, index: usize, switch_raw: Option<u64>) -> bool {
        match self.signals[index].mux {
            Mux::Plain | Mux::Switch => true,
            Mux::Selected(v) => switch_raw == Some(v),
        }
    }

    /// Checks the payload length against the definition.
    pub fn check_dlc(&self, frame: &CanFrame) -> Result<(), DecodeError> {
        if frame.dlc != self.dlc {
            return Err(DecodeError::WrongDlc {
                expected: self.dlc,
                got: frame.dlc,
            });
        }
        Ok(())
    }

    /// One signal's value from a frame already matched to this message:
    /// range-checked.
    pub fn decode_signal(&self, frame: &CanFrame, index: usize) -> Result<f64, DecodeError> {
        let spec = &self.signals[index];
        let value = spec.value(&frame.data);
        if !spec.in_range(value) {
            return Err(DecodeError::OutOfRange {
                signal: index,
                value,
            });
        }
        Ok(value)
    }

    /// Every signal present in the frame, range-checked.
    pub fn decode(&self, message: usize, frame: &CanFrame) -> Result<Decoded, DecodeError> {
        self.check_dlc(frame)?;
        let switch_raw = self
            .multiplexor
            .map(|i| self.signals[i].extract(&frame.data));
        if let Some(raw) = switch_raw
            && !self.signals.iter().any(|s| s.mux == Mux::Selected(raw))
            && self
                .signals
                .iter()
                .any(|s| matches!(s.mux, Mux::Selected(_)))
        {
            return Err(DecodeError::UnknownMux { raw });
        }
        let mut out = Decoded {
            message,
            len: 0,
            values: [(0, 0.0); MAX_SIGNALS],
        };
        for index in 0..self.signals.len().min(MAX_SIGNALS) {
            if !self.selected(index, switch_raw) {
                continue;
            }
            let value = self.decode_signal(frame, index)?;
            out.values[out.len] = (index as u16, value);
            out.len += 1;
        }
        Ok(out)
    }

    /// A frame with the given `(signal index, value)` pairs. Every signal the
    /// multiplexor selects must be given once; the switch's value decides
    /// which multiplexed signals belong.
    pub fn encode(&self, values: &[(usize, f64)]) -> Result<CanFrame, EncodeError> {
        let mut data = [0u8; 8];
        let switch_raw = match self.multiplexor {
            Some(i) => {
                let value = values
                    .iter()
                    .find(|(s, _)| *s == i)
                    .map(|&(_, v)| v)
                    .ok_or(EncodeError::Missing { signal: i })?;
                Some(self.signals[i].raw_for(value)?)
            }
            None => None,
        };
        for &(index, _) in values {
            if index >= self.signals.len() {
                return Err(EncodeError::Missing { signal: index });
            }
            if !self.selected(index, switch_raw) {
                return Err(EncodeError::NotSelected { signal: index });
            }
        }
        for (index, spec) in self.signals.iter().enumerate() {
            if !self.selected(index, switch_raw) {
                continue;
            }
            let value = values
                .iter()
                .find(|(s, _)| *s == index)
                .map(|&(_, v)| v)
                .ok_or(EncodeError::Missing { signal: index })?;
            spec.encode_into(&mut data, value)?;
        }
        Ok(CanFrame::with_dlc(self.id, self.extended, self.dlc, data))
    }

    /// Checks the signals against each other: no two that can be present
    /// together share a bit, and multiplexed ones have a switch.
    pub fn check_layout(&self) -> Result<(), (usize, LayoutError)> {
        for (i, a) in self.signals.iter().enumerate() {
            if matches!(a.mux, Mux::Selected(_)) && self.multiplexor.is_none() {
                return Err((i, LayoutError::NoSwitch));
            }
            for (j, b) in self.signals.iter().enumerate().take(i) {
                let exclusive =
                    matches!((a.mux, b.mux), (Mux::Selected(x), Mux::Selected(y)) if x != y);
                if !exclusive && a.occupied_bits() & b.occupied_bits() != 0 {
                    return Err((i, LayoutError::Overlap(self.signals[j].name.clone())));
                }
            }
        }
        Ok(())
    }
}

impl SignalTable {
    pub fn new(messages: Vec<MessageSpec>) -> Self {
        SignalTable { messages }
    }

    pub fn messages(&self) -> &[MessageSpec] {
        &self.messages
    }

    pub fn message(&self, index: usize) -> Option<&MessageSpec> {
        self.messages.get(index)
    }

    pub fn message_index(&self, name: &str) -> Option<usize> {
        self.messages.iter().position(|m| m.name == name)
    }

    /// The message a frame's identifier belongs to.
    pub fn find(&self, id: u32, extended: bool) -> Option<usize> {
        self.messages
            .iter()
            .position(|m| m.id == id && m.extended == extended)
    }

    /// Decodes any data frame of the table.
    pub fn decode(&self, frame: &CanFrame) -> Option<Result<Decoded, DecodeError>> {
        let index = self.find(frame.id, frame.extended)?;
        Some(self.messages[index].decode(index, frame))
    }

    /// Encodes message `index` from `(signal index, value)` pairs.
    pub fn encode(&self, index: usize, values: &[(usize, f64)]) -> Result<CanFrame, EncodeError> {
        self.messages
            .get(index)
            .ok_or(EncodeError::NoMessage { message: index })?
            .encode(values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sig(start: u64, length: u64, order: ByteOrder, signed: bool) -> SignalSpec {
        SignalSpec::new(
            "s",
            start,
            length,
            order,
            signed,
            1.0,
            0.0,
            (0.0, 0.0),
            "",
            Mux::Plain,
            8,
        )
        .expect("valid")
    }

    #[test]
    fn intel_signals_take_their_lsb_at_the_start_bit() {
        let s = sig(4, 12, ByteOrder::LittleEndian, false);
        let mut data = [0u8; 8];
        s.insert(&mut data, 0xABC);
        assert_eq!(data[..3], [0xC0, 0xAB, 0x00]);
        assert_eq!(s.extract(&data), 0xABC);
    }

    #[test]
    fn motorola_signals_take_their_msb_at_the_start_bit_and_run_down_the_sawtooth() {
        // Start bit 7 = MSB of byte 0; 16 bits big-endian fill bytes 0 and 1.
        let s = sig(7, 16, ByteOrder::BigEndian, false);
        let mut data = [0u8; 8];
        s.insert(&mut data, 0x1234);
        assert_eq!(data[..2], [0x12, 0x34]);
        assert_eq!(s.extract(&data), 0x1234);
        // Start bit 3, 12 bits: the low nibble of byte 0, then byte 1.
        let s = sig(3, 12, ByteOrder::BigEndian, false);
        let mut data = [0u8; 8];
        s.insert(&mut data, 0xABC);
        assert_eq!(data[..2], [0x0A, 0xBC]);
        assert_eq!(s.extract(&data), 0xABC);
    }

    #[test]
    fn signed_raw_values_are_sign_extended() {
        let s = sig(0, 12, ByteOrder::LittleEndian, true);
        let mut data = [0u8; 8];
        s.insert(&mut data, s.raw_for(-3.0).expect("fits"));
        assert_eq!(s.value(&data), -3.0);
        let s = sig(0, 64, ByteOrder::LittleEndian, true);
        let mut data = [0u8; 8];
        s.insert(&mut data, s.raw_for(-1.0).expect("fits"));
        assert_eq!(data, [0xFF; 8]);
        assert_eq!(s.value(&data), -1.0);
    }

    #[test]
    fn a_value_beyond_the_raw_width_or_the_range_is_refused() {
        let s = sig(0, 8, ByteOrder::LittleEndian, false);
        assert!(matches!(
            s.raw_for(256.0),
            Err(EncodeError::RawOverflow { .. })
        ));
        assert!(matches!(
            s.raw_for(-1.0),
            Err(EncodeError::RawOverflow { .. })
        ));
        assert!(matches!(
            s.raw_for(f64::NAN),
            Err(EncodeError::NotFinite { .. })
        ));
        let ranged = SignalSpec::new(
            "p",
            0,
            16,
            ByteOrder::LittleEndian,
            false,
            0.01,
            0.0,
            (0.0, 250.0),
            "bar",
            Mux::Plain,
            2,
        )
        .expect("valid");
        assert!(matches!(
            ranged.raw_for(250.5),
            Err(EncodeError::OutOfRange { .. })
        ));
        assert_eq!(ranged.raw_for(250.0), Ok(25000));
        // 25000 * 0.01 is 250.00000000000003: still in range on decode.
        assert!(ranged.in_range(25000.0 * 0.01));
        assert!(!ranged.in_range(250.02));
    }

    #[test]
    fn signals_that_leave_the_payload_are_refused_at_load() {
        let err = SignalSpec::new(
            "x",
            60,
            8,
            ByteOrder::LittleEndian,
            false,
            1.0,
            0.0,
            (0.0, 0.0),
            "",
            Mux::Plain,
            8,
        );
        assert!(matches!(err, Err(LayoutError::Placement { .. })));
        // Motorola start bit 0 is the LSB of byte 0: two bits run into byte 1.
        let err = SignalSpec::new(
            "x",
            0,
            2,
            ByteOrder::BigEndian,
            false,
            1.0,
            0.0,
            (0.0, 0.0),
            "",
            Mux::Plain,
            1,
        );
        assert!(matches!(err, Err(LayoutError::Placement { .. })));
    }

    #[test]
    fn overlap_masks_agree_for_both_byte_orders() {
        let intel = sig(8, 8, ByteOrder::LittleEndian, false);
        let motorola = sig(15, 8, ByteOrder::BigEndian, false);
        assert_eq!(intel.occupied_bits(), motorola.occupied_bits());
        assert_eq!(intel.occupied_bits(), 0xFF00);
    }
}
