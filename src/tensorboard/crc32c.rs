//! CRC-32C (Castagnoli), the checksum TFRecord framing uses, and TFRecord's masking of it.

/// The reflected Castagnoli polynomial.
const POLYNOMIAL: u32 = 0x82F6_3B78;

/// One table entry per byte value, built at compile time: a byte at a time is fast enough
/// for a few kilobytes of metrics per second.
const TABLE: [u32; 256] = table();

const fn table() -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ POLYNOMIAL } else { c >> 1 };
            bit += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

/// CRC-32C of `data`.
pub(crate) fn crc32c(data: &[u8]) -> u32 {
    !data.iter().fold(!0u32, |c, &b| TABLE[((c ^ u32::from(b)) & 0xff) as usize] ^ (c >> 8))
}

/// TFRecord's masked CRC: a CRC stored next to data that itself holds CRCs would otherwise
/// be easy to confuse with them.
pub(crate) fn masked(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_check_value_and_the_rfc_3720_vectors() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
        // RFC 3720, B.4: 32 bytes of zeros, of ones, ascending.
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
        let ascending: Vec<u8> = (0..32).collect();
        assert_eq!(crc32c(&ascending), 0x46DD_794E);
    }

    #[test]
    fn masking_rotates_and_adds_the_constant() {
        // Worked by hand: 1 rotated right by 15 is 1 << 17.
        assert_eq!(masked(0), 0xa282_ead8);
        assert_eq!(masked(1), 0x0002_0000u32.wrapping_add(0xa282_ead8));
        assert_eq!(masked(u32::MAX), u32::MAX.wrapping_add(0xa282_ead8));
        assert_eq!(masked(0x0000_8000), 0x0000_0001 + 0xa282_ead8);
    }
}
