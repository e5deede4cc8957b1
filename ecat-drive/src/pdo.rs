//! The process data of one CiA 402 axis in cyclic synchronous torque (mode 10), as the
//! MainDevice maps it in PRE-OP, and the conversions between it and the drive API's
//! units. Pure: byte slices in, values out.
//!
//! RxPDO 0x1600 (outputs, 5 bytes): controlword 0x6040 (u16), modes of operation 0x6060
//! (i8), target torque 0x6071 (i16, thousandths of the rated torque 0x6076).
//! TxPDO 0x1A00 (inputs, 10 bytes): statusword 0x6041 (u16), position actual value
//! 0x6064 (i32, encoder increments), torque actual value 0x6077 (i16, thousandths of
//! the rated torque), error code 0x603F (u16). Little endian, in mapping order.

/// Cyclic synchronous torque.
pub const MODE_CST: i8 = 10;

/// The mapping entries, as written to 0x1600 and 0x1A00: index << 16 | subindex << 8 |
/// bits.
pub const RX_MAPPING: [u32; 3] = [0x6040_0010, 0x6060_0008, 0x6071_0010];
pub const TX_MAPPING: [u32; 4] = [0x6041_0010, 0x6064_0020, 0x6077_0010, 0x603F_0010];

/// Bytes of one axis' outputs and inputs.
pub const RX_BYTES: usize = 5;
pub const TX_BYTES: usize = 10;

/// Bytes a mapping takes (its entries' bits, whole bytes).
pub fn mapped_bytes(mapping: &[u32]) -> usize {
    mapping.iter().map(|e| (e & 0xFF) as usize).sum::<usize>() / 8
}

/// One axis' outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Outputs {
    pub controlword: u16,
    pub mode: i8,
    pub target_torque: i16,
}

impl Outputs {
    /// Writes into the axis' output bytes; `Err` if they are not [`RX_BYTES`] long.
    pub fn write(&self, out: &mut [u8]) -> Result<(), usize> {
        if out.len() != RX_BYTES {
            return Err(out.len());
        }
        out[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        out[2] = self.mode.to_le_bytes()[0];
        out[3..5].copy_from_slice(&self.target_torque.to_le_bytes());
        Ok(())
    }
}

/// One axis' inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inputs {
    pub statusword: u16,
    pub position: i32,
    pub torque: i16,
    pub error_code: u16,
}

impl Inputs {
    /// Reads the axis' input bytes; `Err` with their length if not [`TX_BYTES`].
    pub fn read(bytes: &[u8]) -> Result<Self, usize> {
        let b: &[u8; TX_BYTES] = bytes.try_into().map_err(|_| bytes.len())?;
        Ok(Self {
            statusword: u16::from_le_bytes([b[0], b[1]]),
            position: i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
            torque: i16::from_le_bytes([b[6], b[7]]),
            error_code: u16::from_le_bytes([b[8], b[9]]),
        })
    }
}

/// A command in motor N·m as the target torque in thousandths of `rated_n_m`, rounded
/// and saturated to the i16 range (±32.767 × rated); 0 for a non-finite command (the
/// drive server has refused those before; this is the last guard).
pub fn target_torque(command_n_m: f64, rated_n_m: f64) -> i16 {
    let t = (command_n_m / rated_n_m * 1000.0).round();
    if t.is_finite() {
        t.clamp(f64::from(i16::MIN + 1), f64::from(i16::MAX)) as i16
    } else {
        0
    }
}

/// A torque in thousandths of `rated_n_m` as N·m.
pub fn torque_n_m(permille: i16, rated_n_m: f64) -> f64 {
    f64::from(permille) * rated_n_m / 1000.0
}

/// The position actual value (encoder increments, i32) as the feedback's wrapping
/// counts: the same bits, read as the 32-bit counter the handshake agreed (the
/// controller's decoder unwraps it and applies the gear, sign and offset).
pub const fn counts(position: i32) -> u32 {
    position as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mapping_is_five_bytes_out_and_ten_in_and_round_trips() {
        assert_eq!(mapped_bytes(&RX_MAPPING), RX_BYTES);
        assert_eq!(mapped_bytes(&TX_MAPPING), TX_BYTES);
        let o = Outputs {
            controlword: 0x000F,
            mode: MODE_CST,
            target_torque: -1234,
        };
        let mut bytes = [0xFFu8; RX_BYTES];
        o.write(&mut bytes).unwrap();
        assert_eq!(bytes, [0x0F, 0x00, 0x0A, 0x2E, 0xFB]);
        assert_eq!(o.write(&mut [0u8; 4]), Err(4), "a slice of another length");
        let raw = [0x37, 0x02, 0x78, 0x56, 0x34, 0x12, 0x18, 0xFC, 0x10, 0x23];
        assert_eq!(
            Inputs::read(&raw).unwrap(),
            Inputs {
                statusword: 0x0237,
                position: 0x1234_5678,
                torque: -1000,
                error_code: 0x2310,
            }
        );
        assert_eq!(Inputs::read(&raw[..9]), Err(9));
    }

    #[test]
    fn torque_is_in_thousandths_of_the_rated_torque_saturated_and_never_non_finite() {
        assert_eq!(target_torque(0.5, 2.0), 250);
        assert_eq!(
            target_torque(-0.0015, 1.0),
            -2,
            "rounded half away from zero"
        );
        assert_eq!(target_torque(1e9, 1.0), i16::MAX);
        assert_eq!(target_torque(-1e9, 1.0), -i16::MAX);
        assert_eq!(target_torque(f64::NAN, 1.0), 0);
        assert_eq!(target_torque(f64::INFINITY, 1.0), 0);
        assert_eq!(torque_n_m(250, 2.0), 0.5);
        for u in [-3.2, -0.01, 0.0, 0.7, 31.0] {
            let back = torque_n_m(target_torque(u, 1.5), 1.5);
            assert!((back - u).abs() <= 0.5e-3 * 1.5, "{u} -> {back}");
        }
    }

    #[test]
    fn positions_wrap_as_a_32_bit_counter_the_decoder_unwraps() {
        // Across the i32 wrap the counter goes on by one count.
        let spec = hal::EncoderSpec::rotary_counts(8192.0, 120.0);
        let mut d = hal::encoder::EncoderDecoder::new(spec);
        let a = d.decode(counts(i32::MAX));
        let b = d.decode(counts(i32::MIN));
        assert!((b - a - spec.resolution()).abs() < 1e-12, "{a} {b}");
        assert_eq!(counts(-1), u32::MAX);
    }
}
