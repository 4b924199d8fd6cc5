//! The protocol-buffers wire format, encoding only: the few field kinds an ONNX model uses.
//!
//! A message is a sequence of fields, each a key `(field_number << 3) | wire_type` as a
//! varint, then the value: a varint (wire type 0: ints, enums), four little-endian bytes
//! (wire type 5: float), or a varint length and that many bytes (wire type 2: strings,
//! bytes, nested messages, packed repeated numbers). Fields may come in any order and a
//! repeated field is its field written once per element, so a writer that appends is all
//! ONNX needs; no protobuf crate, no generated code.

/// Wire type of varints (int64, int32, enums).
const VARINT: u8 = 0;
/// Wire type of length-delimited values (strings, bytes, messages, packed numbers).
const LEN: u8 = 2;
/// Wire type of 32-bit values (float).
const FIXED32: u8 = 5;

/// One message being written: fields are appended in the order they are given.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct Message {
    buf: Vec<u8>,
}

impl Message {
    /// An empty message.
    pub(crate) fn new() -> Self {
        Self::default()
    }

    /// The encoded bytes.
    pub(crate) fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn key(&mut self, field: u32, wire_type: u8) {
        put_varint(&mut self.buf, (u64::from(field) << 3) | u64::from(wire_type));
    }

    /// An `int64` or `int32` field (negative values take ten bytes, as protobuf encodes them).
    pub(crate) fn int64(&mut self, field: u32, value: i64) -> &mut Self {
        self.key(field, VARINT);
        // Two's complement: protobuf's int64 (not the zigzag sint64).
        put_varint(&mut self.buf, value as u64);
        self
    }

    /// A `float` field.
    pub(crate) fn float(&mut self, field: u32, value: f32) -> &mut Self {
        self.key(field, FIXED32);
        self.buf.extend_from_slice(&value.to_le_bytes());
        self
    }

    /// A `bytes` field.
    pub(crate) fn bytes(&mut self, field: u32, value: &[u8]) -> &mut Self {
        self.key(field, LEN);
        put_varint(&mut self.buf, value.len() as u64);
        self.buf.extend_from_slice(value);
        self
    }

    /// A `string` field.
    pub(crate) fn string(&mut self, field: u32, value: &str) -> &mut Self {
        self.bytes(field, value.as_bytes())
    }

    /// A nested message field (one element of a repeated one).
    pub(crate) fn message(&mut self, field: u32, value: &Message) -> &mut Self {
        self.bytes(field, &value.buf)
    }

    /// A packed `repeated int64` field (proto3's default encoding for repeated numbers).
    pub(crate) fn packed_int64(&mut self, field: u32, values: &[i64]) -> &mut Self {
        let mut packed = Vec::with_capacity(values.len());
        for &v in values {
            put_varint(&mut packed, v as u64);
        }
        self.bytes(field, &packed)
    }
}

/// Appends `value` as a base-128 varint: seven bits a byte, low bits first, the high bit
/// set on every byte but the last.
fn put_varint(buf: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        buf.push((value as u8 & 0x7f) | 0x80);
        value >>= 7;
    }
    buf.push(value as u8);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The examples of the protobuf encoding guide: 150 in field 1, "testing" in field 2,
    /// a nested message in field 3, packed 3, 270, 86942 in field 4.
    #[test]
    fn fields_encode_as_the_protobuf_encoding_guide_shows() {
        let mut m = Message::new();
        m.int64(1, 150);
        assert_eq!(m.clone().into_bytes(), [0x08, 0x96, 0x01]);

        let mut s = Message::new();
        s.string(2, "testing");
        assert_eq!(s.clone().into_bytes(), [0x12, 0x07, b't', b'e', b's', b't', b'i', b'n', b'g']);

        let mut outer = Message::new();
        outer.message(3, &m);
        assert_eq!(outer.into_bytes(), [0x1a, 0x03, 0x08, 0x96, 0x01]);

        let mut p = Message::new();
        p.packed_int64(4, &[3, 270, 86942]);
        assert_eq!(p.into_bytes(), [0x22, 0x06, 0x03, 0x8e, 0x02, 0x9e, 0xa7, 0x05]);
    }

    #[test]
    fn negative_ints_take_ten_bytes_and_floats_four_little_endian() {
        let mut m = Message::new();
        m.int64(1, -1);
        assert_eq!(m.into_bytes(), [0x08, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01]);
        let mut f = Message::new();
        f.float(2, 1.0);
        assert_eq!(f.into_bytes(), [0x15, 0x00, 0x00, 0x80, 0x3f]);
    }

    /// A field number above 15 takes a two-byte key (ONNX's AttributeProto.type is field 20).
    #[test]
    fn field_numbers_above_fifteen_take_two_key_bytes() {
        let mut m = Message::new();
        m.int64(20, 1);
        assert_eq!(m.into_bytes(), [0xa0, 0x01, 0x01]);
    }
}
