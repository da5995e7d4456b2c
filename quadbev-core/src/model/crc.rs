//! CRC-32 as in IEEE 802.3 (and zlib, PNG): reflected polynomial `0xEDB88320`, initial value
//! `0xFFFFFFFF`, final xor `0xFFFFFFFF`. Table driven, one byte per step, with the 256-entry
//! table computed at compile time (1 KiB of flash).
//!
//! Check value: `crc32(b"123456789") == 0xCBF43926`.

/// The reflected IEEE 802.3 polynomial.
pub const POLY: u32 = 0xEDB8_8320;

const fn make_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ POLY } else { c >> 1 };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

static TABLE: [u32; 256] = make_table();

/// An incremental CRC-32: feed bytes with [`Crc32::update`], read the value with
/// [`Crc32::finish`].
#[derive(Debug, Clone, Copy)]
pub struct Crc32 {
    state: u32,
}

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A CRC over no bytes yet.
    pub const fn new() -> Self {
        Self { state: 0xFFFF_FFFF }
    }

    /// Feeds `bytes`.
    #[inline]
    pub fn update(&mut self, bytes: &[u8]) {
        let mut c = self.state;
        for &b in bytes {
            // The index is masked to 0..=255, so it is always within the table.
            c = TABLE[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
        }
        self.state = c;
    }

    /// Feeds `n` zero bytes.
    pub fn update_zeros(&mut self, n: usize) {
        for _ in 0..n {
            self.update(&[0]);
        }
    }

    /// The CRC of every byte fed so far.
    pub const fn finish(&self) -> u32 {
        self.state ^ 0xFFFF_FFFF
    }
}

/// CRC-32 of `bytes`.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = Crc32::new();
    c.update(bytes);
    c.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-by-bit definition, independent of the table.
    fn crc32_bitwise(bytes: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                let lsb = c & 1;
                c >>= 1;
                if lsb != 0 {
                    c ^= POLY;
                }
            }
        }
        !c
    }

    #[test]
    fn standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn hand_cases() {
        // Empty input: init and final xor cancel.
        assert_eq!(crc32(b""), 0);
        // One zero byte: TABLE[0xFF] ^ 0x00FFFFFF, inverted. TABLE[0xFF] = 0x2D02EF8D.
        assert_eq!(TABLE[0xFF], 0x2D02_EF8D);
        assert_eq!(crc32(&[0]), !(0x2D02_EF8D ^ 0x00FF_FFFF));
        assert_eq!(crc32(&[0]), 0xD202_EF8D);
        // Widely published values (zlib's crc32).
        assert_eq!(crc32(b"a"), 0xE8B7_BE43);
        assert_eq!(crc32(b"abc"), 0x3524_41C2);
        assert_eq!(
            crc32(b"The quick brown fox jumps over the lazy dog"),
            0x414F_A339
        );
        // Table entries of the polynomial itself: TABLE[128] = POLY (one step shifts bit 7 out
        // after seven plain shifts), TABLE[1] = 0x77073096.
        assert_eq!(TABLE[128], POLY);
        assert_eq!(TABLE[1], 0x7707_3096);
    }

    #[test]
    fn matches_bitwise_and_incremental() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 + i / 13) as u8).collect();
        let whole = crc32(&data);
        assert_eq!(whole, crc32_bitwise(&data));
        for split in [0, 1, 17, 500, 999, 1000] {
            let mut c = Crc32::new();
            c.update(&data[..split]);
            c.update(&data[split..]);
            assert_eq!(c.finish(), whole, "split at {split}");
        }
        let mut z = Crc32::new();
        z.update(b"ab");
        z.update_zeros(5);
        assert_eq!(z.finish(), crc32(b"ab\0\0\0\0\0"));
    }

    #[test]
    fn every_single_bit_flip_changes_the_crc() {
        let data: Vec<u8> = (0..64u8).collect();
        let base = crc32(&data);
        for i in 0..data.len() {
            for bit in 0..8 {
                let mut d = data.clone();
                d[i] ^= 1 << bit;
                assert_ne!(crc32(&d), base, "byte {i} bit {bit}");
            }
        }
    }
}
