//! RTDE variable types ([`VariableType`], parsed from the type names of a recipe answer) and
//! values ([`Value`]), with their big-endian wire encoding.
//!
//! Sizes on the wire: BOOL and UINT8 1 byte, UINT32 and INT32 4, UINT64 and DOUBLE 8,
//! VECTOR3D 24, VECTOR6D 48, VECTOR6INT32 and VECTOR6UINT32 24. All multi-byte values are
//! big-endian, doubles IEEE 754. Encoding writes into and decoding reads from caller-provided
//! slices: no allocation.

/// Why bytes are not a value of a type (or a buffer cannot hold one).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ValueError {
    #[error("RTDE {ty} needs {needed} bytes, {got} left")]
    Short { ty: VariableType, needed: usize, got: usize },
    #[error("RTDE BOOL byte is 0x{0:02X}, must be 0 or 1")]
    BadBool(u8),
    #[error("RTDE value of type {got} where the recipe has {expected}")]
    WrongType { expected: VariableType, got: VariableType },
}

/// A variable type of the RTDE protocol, as named in recipe answers (`"VECTOR6D"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, strum::EnumString, strum::IntoStaticStr, strum::Display)]
pub enum VariableType {
    #[strum(serialize = "BOOL")]
    Bool,
    #[strum(serialize = "UINT8")]
    Uint8,
    #[strum(serialize = "UINT32")]
    Uint32,
    #[strum(serialize = "UINT64")]
    Uint64,
    #[strum(serialize = "INT32")]
    Int32,
    #[strum(serialize = "DOUBLE")]
    Double,
    #[strum(serialize = "VECTOR3D")]
    Vector3d,
    #[strum(serialize = "VECTOR6D")]
    Vector6d,
    #[strum(serialize = "VECTOR6INT32")]
    Vector6Int32,
    #[strum(serialize = "VECTOR6UINT32")]
    Vector6Uint32,
}

impl VariableType {
    /// Bytes of one value on the wire.
    pub const fn size(self) -> usize {
        match self {
            Self::Bool | Self::Uint8 => 1,
            Self::Uint32 | Self::Int32 => 4,
            Self::Uint64 | Self::Double => 8,
            Self::Vector3d | Self::Vector6Int32 | Self::Vector6Uint32 => 24,
            Self::Vector6d => 48,
        }
    }
    /// The protocol's name (`"DOUBLE"`).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// One RTDE value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

fn arr<const N: usize>(b: &[u8], at: usize) -> [u8; N] {
    let mut out = [0u8; N];
    out.copy_from_slice(&b[at..at + N]);
    out
}

impl Value {
    /// The type of this value.
    pub fn variable_type(&self) -> VariableType {
        match self {
            Self::Bool(_) => VariableType::Bool,
            Self::Uint8(_) => VariableType::Uint8,
            Self::Uint32(_) => VariableType::Uint32,
            Self::Uint64(_) => VariableType::Uint64,
            Self::Int32(_) => VariableType::Int32,
            Self::Double(_) => VariableType::Double,
            Self::Vector3d(_) => VariableType::Vector3d,
            Self::Vector6d(_) => VariableType::Vector6d,
            Self::Vector6Int32(_) => VariableType::Vector6Int32,
            Self::Vector6Uint32(_) => VariableType::Vector6Uint32,
        }
    }

    /// Reads a value of type `ty` from the start of `bytes` (extra bytes are ignored).
    pub fn decode(ty: VariableType, bytes: &[u8]) -> Result<Self, ValueError> {
        let needed = ty.size();
        if bytes.len() < needed {
            return Err(ValueError::Short { ty, needed, got: bytes.len() });
        }
        let f64_at = |i: usize| f64::from_be_bytes(arr(bytes, 8 * i));
        Ok(match ty {
            VariableType::Bool => match bytes[0] {
                0 => Self::Bool(false),
                1 => Self::Bool(true),
                other => return Err(ValueError::BadBool(other)),
            },
            VariableType::Uint8 => Self::Uint8(bytes[0]),
            VariableType::Uint32 => Self::Uint32(u32::from_be_bytes(arr(bytes, 0))),
            VariableType::Int32 => Self::Int32(i32::from_be_bytes(arr(bytes, 0))),
            VariableType::Uint64 => Self::Uint64(u64::from_be_bytes(arr(bytes, 0))),
            VariableType::Double => Self::Double(f64_at(0)),
            VariableType::Vector3d => Self::Vector3d(std::array::from_fn(f64_at)),
            VariableType::Vector6d => Self::Vector6d(std::array::from_fn(f64_at)),
            VariableType::Vector6Int32 => {
                Self::Vector6Int32(std::array::from_fn(|i| i32::from_be_bytes(arr(bytes, 4 * i))))
            }
            VariableType::Vector6Uint32 => {
                Self::Vector6Uint32(std::array::from_fn(|i| u32::from_be_bytes(arr(bytes, 4 * i))))
            }
        })
    }

    /// Writes the value at the start of `out`; returns the bytes written.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, ValueError> {
        let ty = self.variable_type();
        let needed = ty.size();
        if out.len() < needed {
            return Err(ValueError::Short { ty, needed, got: out.len() });
        }
        match self {
            Self::Bool(b) => out[0] = u8::from(*b),
            Self::Uint8(v) => out[0] = *v,
            Self::Uint32(v) => out[..4].copy_from_slice(&v.to_be_bytes()),
            Self::Int32(v) => out[..4].copy_from_slice(&v.to_be_bytes()),
            Self::Uint64(v) => out[..8].copy_from_slice(&v.to_be_bytes()),
            Self::Double(v) => out[..8].copy_from_slice(&v.to_be_bytes()),
            Self::Vector3d(v) => {
                v.iter().enumerate().for_each(|(i, x)| out[8 * i..8 * i + 8].copy_from_slice(&x.to_be_bytes()))
            }
            Self::Vector6d(v) => {
                v.iter().enumerate().for_each(|(i, x)| out[8 * i..8 * i + 8].copy_from_slice(&x.to_be_bytes()))
            }
            Self::Vector6Int32(v) => {
                v.iter().enumerate().for_each(|(i, x)| out[4 * i..4 * i + 4].copy_from_slice(&x.to_be_bytes()))
            }
            Self::Vector6Uint32(v) => {
                v.iter().enumerate().for_each(|(i, x)| out[4 * i..4 * i + 4].copy_from_slice(&x.to_be_bytes()))
            }
        }
        Ok(needed)
    }

    /// As a DOUBLE.
    pub fn as_f64(&self) -> Result<f64, ValueError> {
        match self {
            Self::Double(v) => Ok(*v),
            other => Err(ValueError::WrongType { expected: VariableType::Double, got: other.variable_type() }),
        }
    }
    /// As a VECTOR6D.
    pub fn as_vector6d(&self) -> Result<[f64; 6], ValueError> {
        match self {
            Self::Vector6d(v) => Ok(*v),
            other => Err(ValueError::WrongType { expected: VariableType::Vector6d, got: other.variable_type() }),
        }
    }
    /// As an INT32.
    pub fn as_i32(&self) -> Result<i32, ValueError> {
        match self {
            Self::Int32(v) => Ok(*v),
            other => Err(ValueError::WrongType { expected: VariableType::Int32, got: other.variable_type() }),
        }
    }
    /// As a UINT32.
    pub fn as_u32(&self) -> Result<u32, ValueError> {
        match self {
            Self::Uint32(v) => Ok(*v),
            other => Err(ValueError::WrongType { expected: VariableType::Uint32, got: other.variable_type() }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::str::FromStr;

    #[test]
    fn type_names_parse_and_print_as_the_protocol_spells_them() {
        let all = [
            ("BOOL", VariableType::Bool, 1),
            ("UINT8", VariableType::Uint8, 1),
            ("UINT32", VariableType::Uint32, 4),
            ("UINT64", VariableType::Uint64, 8),
            ("INT32", VariableType::Int32, 4),
            ("DOUBLE", VariableType::Double, 8),
            ("VECTOR3D", VariableType::Vector3d, 24),
            ("VECTOR6D", VariableType::Vector6d, 48),
            ("VECTOR6INT32", VariableType::Vector6Int32, 24),
            ("VECTOR6UINT32", VariableType::Vector6Uint32, 24),
        ];
        for (name, ty, size) in all {
            assert_eq!(VariableType::from_str(name), Ok(ty));
            assert_eq!(ty.name(), name);
            assert_eq!(ty.size(), size);
        }
        assert!(VariableType::from_str("NOT_FOUND").is_err());
        assert!(VariableType::from_str("double").is_err());
    }

    #[test]
    fn values_encode_big_endian_byte_for_byte() {
        let mut b = [0u8; 48];
        assert_eq!(Value::Double(1.0).encode(&mut b), Ok(8));
        assert_eq!(&b[..8], &[0x3F, 0xF0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(Value::Int32(-2).encode(&mut b), Ok(4));
        assert_eq!(&b[..4], &[0xFF, 0xFF, 0xFF, 0xFE]);
        assert_eq!(Value::Uint32(0x0102_0304).encode(&mut b), Ok(4));
        assert_eq!(&b[..4], &[1, 2, 3, 4]);
        assert_eq!(Value::Uint64(0x0102_0304_0506_0708).encode(&mut b), Ok(8));
        assert_eq!(&b[..8], &[1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(Value::Bool(true).encode(&mut b), Ok(1));
        assert_eq!(b[0], 1);
        let v = Value::Vector6d([0.0, -2.0, 0.5, 0.0, 0.0, 0.0]);
        assert_eq!(v.encode(&mut b), Ok(48));
        assert_eq!(&b[8..16], &[0xC0, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&b[16..24], &[0x3F, 0xE0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(Value::decode(VariableType::Vector6d, &b), Ok(v));
        let v = Value::Vector6Int32([1, -1, 0, 0, 0, 7]);
        assert_eq!(v.encode(&mut b), Ok(24));
        assert_eq!(&b[..8], &[0, 0, 0, 1, 0xFF, 0xFF, 0xFF, 0xFF]);
        assert_eq!(Value::decode(VariableType::Vector6Int32, &b), Ok(v));
    }

    #[test]
    fn short_or_bad_bytes_are_errors() {
        assert_eq!(
            Value::decode(VariableType::Vector6d, &[0u8; 47]),
            Err(ValueError::Short { ty: VariableType::Vector6d, needed: 48, got: 47 })
        );
        assert_eq!(Value::decode(VariableType::Bool, &[2]), Err(ValueError::BadBool(2)));
        assert!(Value::Double(0.0).encode(&mut [0u8; 7]).is_err());
        assert!(Value::Int32(1).as_f64().is_err());
        assert_eq!(Value::decode(VariableType::Double, &[0x40, 0, 0, 0, 0, 0, 0, 0]).and_then(|v| v.as_f64()), Ok(2.0));
    }
}
