//! A minimal protobuf wire-format encoder and decoder.
//!
//! Only what `foxglove.PointCloud` and its descriptor need: varints, fixed32/fixed64
//! and length-delimited fields. Written by hand so the crate needs no code generator.

/// Wire types of the protobuf encoding.
pub const WIRE_VARINT: u8 = 0;
pub const WIRE_FIXED64: u8 = 1;
pub const WIRE_LEN: u8 = 2;
pub const WIRE_FIXED32: u8 = 5;

/// Appends fields to a byte buffer in protobuf wire format.
#[derive(Default, Debug, Clone)]
pub struct Encoder {
    buf: Vec<u8>,
}

impl Encoder {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn raw_varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.buf.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.buf.push(v as u8);
    }

    fn tag(&mut self, field: u32, wire: u8) {
        self.raw_varint((u64::from(field) << 3) | u64::from(wire));
    }

    /// A varint field (uint32/uint64/enum/bool). Negative int32/int64 values are
    /// passed sign-extended to 64 bits, as protobuf requires.
    pub fn varint(&mut self, field: u32, v: u64) {
        self.tag(field, WIRE_VARINT);
        self.raw_varint(v);
    }

    pub fn fixed32(&mut self, field: u32, v: u32) {
        self.tag(field, WIRE_FIXED32);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn double(&mut self, field: u32, v: f64) {
        self.tag(field, WIRE_FIXED64);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn bytes(&mut self, field: u32, v: &[u8]) {
        self.tag(field, WIRE_LEN);
        self.raw_varint(v.len() as u64);
        self.buf.extend_from_slice(v);
    }

    pub fn string(&mut self, field: u32, v: &str) {
        self.bytes(field, v.as_bytes());
    }

    /// An embedded message, encoded by `f` into its own buffer first because the
    /// length prefix must precede it.
    pub fn message(&mut self, field: u32, f: impl FnOnce(&mut Encoder)) {
        let mut inner = Encoder::new();
        f(&mut inner);
        self.bytes(field, &inner.buf);
    }
}

/// The value of one decoded field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Len(&'a [u8]),
    Fixed32([u8; 4]),
}

impl Value<'_> {
    /// Short name of the wire type, for error messages.
    pub fn wire_name(&self) -> &'static str {
        match self {
            Value::Varint(_) => "varint",
            Value::Fixed64(_) => "fixed64",
            Value::Len(_) => "length-delimited",
            Value::Fixed32(_) => "fixed32",
        }
    }
}

/// Iterates over the `(field number, value)` pairs of one message, in wire order.
/// Fields may come in any order and repeat; interpreting them is the caller's job.
#[derive(Debug, Clone)]
pub struct Decoder<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Decoder<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                format!(
                    "field runs past the end of the message at byte {}",
                    self.pos
                )
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn raw_varint(&mut self) -> Result<u64, String> {
        let mut v = 0u64;
        for i in 0..10 {
            let b = *self
                .buf
                .get(self.pos)
                .ok_or_else(|| "varint runs past the end of the message".to_string())?;
            self.pos += 1;
            v |= u64::from(b & 0x7f) << (7 * i);
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("varint longer than 10 bytes".to_string())
    }

    fn next_field(&mut self) -> Result<(u32, Value<'a>), String> {
        let key = self.raw_varint()?;
        let field =
            u32::try_from(key >> 3).map_err(|_| format!("field number {} too large", key >> 3))?;
        if field == 0 {
            return Err("field number 0 is invalid".to_string());
        }
        let value = match (key & 7) as u8 {
            WIRE_VARINT => Value::Varint(self.raw_varint()?),
            WIRE_FIXED64 => Value::Fixed64(self.take(8)?.try_into().expect("8 bytes")),
            WIRE_LEN => {
                let n = self.raw_varint()?;
                let n = usize::try_from(n).map_err(|_| format!("length {n} too large"))?;
                Value::Len(self.take(n)?)
            }
            WIRE_FIXED32 => Value::Fixed32(self.take(4)?.try_into().expect("4 bytes")),
            w => return Err(format!("unsupported wire type {w} for field {field}")),
        };
        Ok((field, value))
    }
}

impl<'a> Iterator for Decoder<'a> {
    type Item = Result<(u32, Value<'a>), String>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.pos >= self.buf.len() {
            return None;
        }
        let r = self.next_field();
        if r.is_err() {
            // Stop after the first error: the rest of the buffer cannot be framed.
            self.pos = self.buf.len();
        }
        Some(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varint_matches_protobuf_spec_examples() {
        // From the protobuf encoding guide: field 1 = 150 is 08 96 01.
        let mut e = Encoder::new();
        e.varint(1, 150);
        assert_eq!(e.into_bytes(), [0x08, 0x96, 0x01]);
        // A negative int32 is sign-extended to ten bytes.
        let mut e = Encoder::new();
        e.varint(2, -1i64 as u64);
        assert_eq!(
            e.into_bytes(),
            [
                0x10, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01
            ]
        );
    }

    #[test]
    fn round_trip_all_wire_types() {
        let mut e = Encoder::new();
        e.varint(1, u64::MAX);
        e.fixed32(4, 0xdead_beef);
        e.double(3, -2.5);
        e.string(2, "world");
        e.message(5, |m| m.varint(1, 7));
        let bytes = e.into_bytes();
        let fields: Vec<_> = Decoder::new(&bytes).collect::<Result<_, _>>().unwrap();
        assert_eq!(fields[0], (1, Value::Varint(u64::MAX)));
        assert_eq!(fields[1], (4, Value::Fixed32(0xdead_beefu32.to_le_bytes())));
        assert_eq!(fields[2], (3, Value::Fixed64((-2.5f64).to_le_bytes())));
        assert_eq!(fields[3], (2, Value::Len(b"world")));
        assert_eq!(fields[4], (5, Value::Len(&[0x08, 7])));
    }

    #[test]
    fn truncated_input_is_an_error() {
        let mut e = Encoder::new();
        e.string(2, "world");
        let bytes = e.into_bytes();
        let r: Result<Vec<_>, _> = Decoder::new(&bytes[..bytes.len() - 1]).collect();
        assert!(r.unwrap_err().contains("past the end"));
    }
}
