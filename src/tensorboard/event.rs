//! The two kinds of TensorBoard `Event` protobuf messages a scalar log needs, encoded by
//! hand (tensorflow/core/util/event.proto and summary.proto): the file-version event that
//! opens every file, and one scalar.
//!
//! ```text
//! Event   { double wall_time = 1; int64 step = 2; string file_version = 3; Summary summary = 5; }
//! Summary { repeated Value value = 1; }
//! Value   { string tag = 1; float simple_value = 2; }
//! ```

/// The version string TensorBoard expects in the first event of a file.
pub(crate) const FILE_VERSION: &str = "brain.Event:2";

/// Wire types of the protobuf encoding.
const FIXED64: u8 = 1;
const LENGTH_DELIMITED: u8 = 2;
const FIXED32: u8 = 5;
const VARINT: u8 = 0;

fn key(out: &mut Vec<u8>, field: u8, wire_type: u8) {
    out.push((field << 3) | wire_type);
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn bytes_field(out: &mut Vec<u8>, field: u8, bytes: &[u8]) {
    key(out, field, LENGTH_DELIMITED);
    varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// The fields every event has; a zero step is left out, as protobuf's own encoders do.
fn header(wall_time: f64, step: i64) -> Vec<u8> {
    let mut out = Vec::new();
    key(&mut out, 1, FIXED64);
    out.extend_from_slice(&wall_time.to_le_bytes());
    if step != 0 {
        key(&mut out, 2, VARINT);
        // int64: a negative step is its two's complement, ten bytes.
        varint(&mut out, step as u64);
    }
    out
}

/// `Event { wall_time, file_version: "brain.Event:2" }`.
pub(crate) fn file_version(wall_time: f64) -> Vec<u8> {
    let mut out = header(wall_time, 0);
    bytes_field(&mut out, 3, FILE_VERSION.as_bytes());
    out
}

/// `Event { wall_time, step, summary { value { tag, simple_value } } }`.
pub(crate) fn scalar(wall_time: f64, step: i64, tag: &str, value: f32) -> Vec<u8> {
    let mut value_msg = Vec::new();
    bytes_field(&mut value_msg, 1, tag.as_bytes());
    key(&mut value_msg, 2, FIXED32);
    value_msg.extend_from_slice(&value.to_le_bytes());
    let mut summary = Vec::new();
    bytes_field(&mut summary, 1, &value_msg);
    let mut out = header(wall_time, step);
    bytes_field(&mut out, 5, &summary);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_version_event_byte_by_byte() {
        let mut want = vec![0x09];
        want.extend_from_slice(&1.5f64.to_le_bytes());
        want.extend_from_slice(&[0x1a, 13]);
        want.extend_from_slice(b"brain.Event:2");
        assert_eq!(file_version(1.5), want);
    }

    #[test]
    fn a_scalar_event_byte_by_byte() {
        let mut want = vec![0x09];
        want.extend_from_slice(&2.25f64.to_le_bytes());
        // step 300 = 0b10_0101100: 0xac 0x02.
        want.extend_from_slice(&[0x10, 0xac, 0x02]);
        // summary (field 5) { value (field 1) { tag (field 1), simple_value (field 2, fixed32) } }
        want.extend_from_slice(&[0x2a, 13, 0x0a, 11, 0x0a, 4]);
        want.extend_from_slice(b"a/bc");
        want.push(0x15);
        want.extend_from_slice(&0.5f32.to_le_bytes());
        assert_eq!(scalar(2.25, 300, "a/bc", 0.5), want);
    }

    #[test]
    fn long_tags_and_negative_steps_take_multi_byte_varints() {
        let tag = "x".repeat(200);
        let e = scalar(0.0, -1, &tag, 1.0);
        // key, then -1 as ten varint bytes.
        assert_eq!(&e[9..20], &[0x10, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01]);
        // value: tag key, 2-byte length, 200 bytes, float key, 4 bytes = 208;
        // summary: its key, 2-byte length, 208 = 211 = 0xd3 0x01 as a varint.
        assert_eq!(&e[20..23], &[0x2a, 0xd3, 0x01]);
        assert_eq!(e.len(), 23 + 211);
    }
}
