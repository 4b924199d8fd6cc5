//! TFRecord framing: each record is its length (u64, little endian), the masked CRC-32C of
//! those 8 bytes, the data, and the masked CRC-32C of the data. A reader can tell a record
//! cut short by a killed writer from a whole one.
use super::crc32c::{crc32c, masked};

/// `data` framed as one TFRecord.
pub(crate) fn frame(data: &[u8]) -> Vec<u8> {
    let length = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&length);
    out.extend_from_slice(&masked(crc32c(&length)).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked(crc32c(data)).to_le_bytes());
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The records of `bytes`, each checked against its CRCs (a test-side reader).
    pub(crate) fn unframe(mut bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut records = Vec::new();
        while !bytes.is_empty() {
            let (length, rest) = bytes.split_at(8);
            let (length_crc, rest) = rest.split_at(4);
            assert_eq!(u32::from_le_bytes(length_crc.try_into().unwrap()), masked(crc32c(length)), "length CRC");
            let n = u64::from_le_bytes(length.try_into().unwrap()) as usize;
            let (data, rest) = rest.split_at(n);
            let (data_crc, rest) = rest.split_at(4);
            assert_eq!(u32::from_le_bytes(data_crc.try_into().unwrap()), masked(crc32c(data)), "data CRC");
            records.push(data.to_vec());
            bytes = rest;
        }
        records
    }

    #[test]
    fn an_empty_record_is_a_zero_length_and_two_checksums() {
        let r = frame(b"");
        assert_eq!(r.len(), 16);
        assert_eq!(&r[..8], &[0u8; 8]);
        assert_eq!(&r[8..12], &masked(crc32c(&[0u8; 8])).to_le_bytes());
        // CRC-32C of nothing is 0, masked: the constant.
        assert_eq!(&r[12..], &0xa282_ead8u32.to_le_bytes());
    }

    #[test]
    fn records_read_back_in_order_and_a_flipped_bit_is_caught() {
        let mut file = frame(b"123456789");
        file.extend(frame(&[7u8; 300]));
        assert_eq!(&file[..8], &9u64.to_le_bytes());
        assert_eq!(&file[12..21], b"123456789");
        assert_eq!(&file[21..25], &masked(0xE306_9283).to_le_bytes());
        assert_eq!(unframe(&file), vec![b"123456789".to_vec(), vec![7u8; 300]]);
        file[14] ^= 1;
        assert!(std::panic::catch_unwind(|| unframe(&file)).is_err());
    }
}
