//! The protobuf wire format, just enough for ONNX: varints, fixed32/64, length-delimited
//! fields, packed repeated scalars. Decoding never panics and never reads out of bounds;
//! every failure is a [`WireError`] with the byte offset.

use std::fmt;

/// A malformed protobuf encoding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WireError {
    /// Byte offset inside the message being decoded.
    pub offset: usize,
    /// The message type being decoded.
    pub message: &'static str,
    /// What is wrong.
    pub reason: String,
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} at byte {}: {}", self.message, self.offset, self.reason)
    }
}

/// One field value as found on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Value<'a> {
    /// Wire type 0.
    Varint(u64),
    /// Wire type 1.
    Fixed64(u64),
    /// Wire type 2: bytes, string, sub-message or packed scalars.
    Bytes(&'a [u8]),
    /// Wire type 5.
    Fixed32(u32),
}

/// Iterates over the fields of one message.
pub struct Decoder<'a> {
    buf: &'a [u8],
    pos: usize,
    message: &'static str,
}

impl<'a> Decoder<'a> {
    /// A decoder over the bytes of one `message` (named in errors).
    pub fn new(buf: &'a [u8], message: &'static str) -> Self {
        Self { buf, pos: 0, message }
    }

    /// An error at the current position.
    pub fn error(&self, reason: impl Into<String>) -> WireError {
        WireError { offset: self.pos, message: self.message, reason: reason.into() }
    }

    fn varint(&mut self) -> Result<u64, WireError> {
        let mut v = 0u64;
        for i in 0..10 {
            let Some(&b) = self.buf.get(self.pos) else {
                return Err(self.error("truncated varint"));
            };
            self.pos += 1;
            v |= u64::from(b & 0x7f) << (7 * i);
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(self.error("varint longer than 10 bytes"))
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => {
                Err(self.error(format!("field of {n} bytes runs past the end ({} left)", self.buf.len() - self.pos)))
            }
        }
    }

    /// The next `(field number, value)`, or `None` at the end of the message.
    #[allow(clippy::should_implement_trait)] // fallible, so not an Iterator
    pub fn next(&mut self) -> Result<Option<(u32, Value<'a>)>, WireError> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let field = (key >> 3) as u32;
        if field == 0 {
            return Err(self.error("field number 0"));
        }
        let value = match key & 7 {
            0 => Value::Varint(self.varint()?),
            1 => {
                let b = self.take(8)?;
                Value::Fixed64(u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
            }
            2 => {
                let n = self.varint()?;
                let n = usize::try_from(n).map_err(|_| self.error("length does not fit in memory"))?;
                Value::Bytes(self.take(n)?)
            }
            5 => {
                let b = self.take(4)?;
                Value::Fixed32(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            }
            wt => return Err(self.error(format!("unsupported wire type {wt} (groups are not used by ONNX)"))),
        };
        Ok(Some((field, value)))
    }

    fn wrong(&self, field: u32, want: &str) -> WireError {
        self.error(format!("field {field} is not {want}"))
    }

    /// A varint field as `i64` (two's complement, as protobuf encodes int64/int32).
    pub fn int(&self, field: u32, v: Value<'_>) -> Result<i64, WireError> {
        match v {
            Value::Varint(x) => Ok(x as i64),
            _ => Err(self.wrong(field, "a varint")),
        }
    }

    /// A length-delimited field.
    pub fn bytes(&self, field: u32, v: Value<'a>) -> Result<&'a [u8], WireError> {
        match v {
            Value::Bytes(b) => Ok(b),
            _ => Err(self.wrong(field, "length-delimited")),
        }
    }

    /// A UTF-8 string field.
    pub fn string(&self, field: u32, v: Value<'a>) -> Result<String, WireError> {
        let b = self.bytes(field, v)?;
        String::from_utf8(b.to_vec()).map_err(|_| self.error(format!("field {field} is not valid UTF-8")))
    }

    /// A float field.
    pub fn float(&self, field: u32, v: Value<'_>) -> Result<f32, WireError> {
        match v {
            Value::Fixed32(x) => Ok(f32::from_bits(x)),
            _ => Err(self.wrong(field, "a fixed32 float")),
        }
    }

    /// Repeated varints, packed or not, appended to `out`.
    pub fn ints(&self, field: u32, v: Value<'_>, out: &mut Vec<i64>) -> Result<(), WireError> {
        match v {
            Value::Varint(x) => out.push(x as i64),
            Value::Bytes(b) => {
                let mut d = Decoder::new(b, self.message);
                while d.pos < b.len() {
                    out.push(d.varint()? as i64);
                }
            }
            _ => return Err(self.wrong(field, "varints")),
        }
        Ok(())
    }

    /// Repeated fixed32 floats, packed or not, appended to `out`.
    pub fn floats(&self, field: u32, v: Value<'_>, out: &mut Vec<f32>) -> Result<(), WireError> {
        match v {
            Value::Fixed32(x) => out.push(f32::from_bits(x)),
            Value::Bytes(b) if b.len() % 4 == 0 => {
                out.extend(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
            }
            _ => return Err(self.wrong(field, "packed fixed32 floats")),
        }
        Ok(())
    }

    /// Repeated fixed64 doubles, packed or not, appended to `out`.
    pub fn doubles(&self, field: u32, v: Value<'_>, out: &mut Vec<f64>) -> Result<(), WireError> {
        match v {
            Value::Fixed64(x) => out.push(f64::from_bits(x)),
            Value::Bytes(b) if b.len() % 8 == 0 => out.extend(
                b.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])),
            ),
            _ => return Err(self.wrong(field, "packed fixed64 doubles")),
        }
        Ok(())
    }
}

/// Builds one message.
#[derive(Debug, Default)]
pub struct Encoder {
    buf: Vec<u8>,
}

impl Encoder {
    /// An empty message.
    pub fn new() -> Self {
        Self::default()
    }

    /// The encoded bytes.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }

    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.buf.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.buf.push(v as u8);
    }

    fn key(&mut self, field: u32, wire_type: u8) {
        self.varint((u64::from(field) << 3) | u64::from(wire_type));
    }

    /// A varint field (int64/int32/enum), always written.
    pub fn int(&mut self, field: u32, v: i64) {
        self.key(field, 0);
        self.varint(v as u64);
    }

    /// A varint field, skipped when 0 (proto3-style default).
    pub fn int_nonzero(&mut self, field: u32, v: i64) {
        if v != 0 {
            self.int(field, v);
        }
    }

    /// A float field, always written.
    pub fn float(&mut self, field: u32, v: f32) {
        self.key(field, 5);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A bytes field, always written.
    pub fn bytes(&mut self, field: u32, b: &[u8]) {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.buf.extend_from_slice(b);
    }

    /// A string field, skipped when empty.
    pub fn string(&mut self, field: u32, s: &str) {
        if !s.is_empty() {
            self.bytes(field, s.as_bytes());
        }
    }

    /// A sub-message field.
    pub fn message(&mut self, field: u32, build: impl FnOnce(&mut Encoder)) {
        let mut sub = Encoder::new();
        build(&mut sub);
        self.bytes(field, &sub.buf);
    }

    /// Packed repeated varints, skipped when empty.
    pub fn packed_ints(&mut self, field: u32, values: &[i64]) {
        if values.is_empty() {
            return;
        }
        let mut sub = Encoder::new();
        for &v in values {
            sub.varint(v as u64);
        }
        self.bytes(field, &sub.buf);
    }

    /// Packed repeated floats, skipped when empty.
    pub fn packed_floats(&mut self, field: u32, values: &[f32]) {
        if !values.is_empty() {
            let b: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            self.bytes(field, &b);
        }
    }

    /// Packed repeated doubles, skipped when empty.
    pub fn packed_doubles(&mut self, field: u32, values: &[f64]) {
        if !values.is_empty() {
            let b: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            self.bytes(field, &b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_scalars_and_negative_ints() {
        let mut e = Encoder::new();
        e.int(1, -3);
        e.float(2, 1.5);
        e.string(3, "hi");
        e.packed_ints(4, &[1, 300, -1]);
        e.message(5, |m| m.int(1, 7));
        let bytes = e.finish();
        let mut d = Decoder::new(&bytes, "Test");
        let (f, v) = d.next().unwrap().unwrap();
        assert_eq!((f, d.int(f, v).unwrap()), (1, -3));
        let (f, v) = d.next().unwrap().unwrap();
        assert_eq!(d.float(f, v).unwrap(), 1.5);
        let (f, v) = d.next().unwrap().unwrap();
        assert_eq!(d.string(f, v).unwrap(), "hi");
        let (f, v) = d.next().unwrap().unwrap();
        let mut ints = vec![];
        d.ints(f, v, &mut ints).unwrap();
        assert_eq!(ints, [1, 300, -1]);
        let (f, v) = d.next().unwrap().unwrap();
        let sub = d.bytes(f, v).unwrap();
        let mut s = Decoder::new(sub, "Sub");
        let (f, v) = s.next().unwrap().unwrap();
        assert_eq!(s.int(f, v).unwrap(), 7);
        assert!(d.next().unwrap().is_none());
    }

    #[test]
    fn malformed_input_is_an_error() {
        for bad in [
            &[0x08][..],
            &[0x0a, 0x05, 1, 2],
            &[0x0b],
            &[0x00, 0x01],
            &[0x08, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
        ] {
            let mut d = Decoder::new(bad, "Test");
            let mut result = Ok(None);
            for _ in 0..4 {
                result = d.next();
                if !matches!(result, Ok(Some(_))) {
                    break;
                }
            }
            assert!(result.is_err(), "{bad:?}");
        }
    }
}
