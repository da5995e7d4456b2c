//! A minimal protobuf writer for the ONNX messages the exporter needs (field numbers from
//! `onnx.proto`): varints, length-delimited fields, fixed32 floats.

/// A message being encoded.
#[derive(Default, Clone)]
pub struct Msg(pub Vec<u8>);

fn varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

impl Msg {
    /// An empty message.
    pub fn new() -> Self {
        Msg(Vec::new())
    }
    fn tag(&mut self, field: u32, wire: u8) {
        varint(&mut self.0, ((field as u64) << 3) | wire as u64);
    }
    /// A varint field (int32, int64, enum); negatives as 10-byte two's complement.
    pub fn int(&mut self, field: u32, v: i64) -> &mut Self {
        self.tag(field, 0);
        varint(&mut self.0, v as u64);
        self
    }
    /// A fixed32 float field.
    pub fn float(&mut self, field: u32, v: f32) -> &mut Self {
        self.tag(field, 5);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// A bytes field.
    pub fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
        self.tag(field, 2);
        varint(&mut self.0, b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    /// A string field.
    pub fn string(&mut self, field: u32, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    /// An embedded message field.
    pub fn msg(&mut self, field: u32, m: &Msg) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodes_the_protobuf_examples() {
        // The protobuf encoding guide: field 1 = 150 -> 08 96 01; field 2 = "testing".
        let mut m = Msg::new();
        m.int(1, 150);
        assert_eq!(m.0, vec![0x08, 0x96, 0x01]);
        let mut m = Msg::new();
        m.string(2, "testing");
        assert_eq!(m.0, b"\x12\x07testing".to_vec());
        let mut m = Msg::new();
        m.int(1, -1);
        assert_eq!(m.0.len(), 11);
        let mut m = Msg::new();
        m.float(2, 1.0);
        assert_eq!(m.0, vec![0x15, 0, 0, 0x80, 0x3f]);
    }
}
