//! The Modbus RTU codec for the subset the Robotiq 2F-85 uses: FC03/FC04 (read holding /
//! input registers), FC16 (write multiple registers), their responses and exception
//! responses (`function | 0x80`), with the CRC-16/MODBUS trailer (low byte first).
//!
//! # Parse, don't validate
//!
//! [`Request::decode`] and [`Response::decode`] turn bytes into a typed frame or a typed
//! [`FrameError`] (short frame, bad CRC, length mismatch, unsupported function); the
//! client then checks a response against the request it sent with [`Response::answers`]
//! (wrong unit id, wrong function, wrong address or count, or the device's exception).
//! Frames are built in fixed-capacity [`FrameBuf`]s: no allocation per frame.
//!
//! # Why the `crc` crate and no Modbus crate
//!
//! CRC-16/MODBUS comes from the `crc` crate's catalogue (`CRC_16_MODBUS`, a table-driven,
//! `no_std`, widely used implementation) rather than a hand-written loop. The frames
//! themselves are written here: the 2F-85 needs three function codes, and a typed response
//! per function with a typed error per failure is less code than adapting a general codec's
//! untyped register vectors and error kinds to them.

use heapless::Vec;

/// Most registers one request of this codec reads or writes (the 2F-85 has 3 + 3; the
/// Modbus limit of 123/125 is not needed, and keeps every buffer small).
pub const MAX_REGISTERS: usize = 16;
/// Longest frame of this codec: FC16 request with [`MAX_REGISTERS`] registers.
pub const MAX_FRAME_LEN: usize = 9 + 2 * MAX_REGISTERS;
/// One RTU frame (ADU: unit id, PDU, CRC).
pub type FrameBuf = Vec<u8, MAX_FRAME_LEN>;
/// The register values of one request or response.
pub type Registers = Vec<u16, MAX_REGISTERS>;

const CRC16: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_MODBUS);

/// CRC-16/MODBUS of `bytes` (sent low byte first).
pub fn crc16(bytes: &[u8]) -> u16 {
    CRC16.checksum(bytes)
}

/// The function codes of this subset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Function {
    /// 0x03 read holding registers (the 2F-85 answers it like FC04).
    ReadHolding,
    /// 0x04 read input registers.
    ReadInput,
    /// 0x10 write multiple registers.
    WriteMultiple,
}

impl Function {
    /// The function code byte.
    pub fn code(self) -> u8 {
        match self {
            Self::ReadHolding => 0x03,
            Self::ReadInput => 0x04,
            Self::WriteMultiple => 0x10,
        }
    }
    /// From a function code byte (without the exception bit).
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0x03 => Some(Self::ReadHolding),
            0x04 => Some(Self::ReadInput),
            0x10 => Some(Self::WriteMultiple),
            _ => None,
        }
    }
}

/// A Modbus exception code (the byte after `function | 0x80`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExceptionCode {
    /// 0x01
    IllegalFunction,
    /// 0x02
    IllegalDataAddress,
    /// 0x03
    IllegalDataValue,
    /// 0x04
    ServerDeviceFailure,
    /// 0x05
    Acknowledge,
    /// 0x06
    ServerDeviceBusy,
    /// Any other code.
    Other(u8),
}

impl ExceptionCode {
    /// From the exception code byte.
    pub fn from_code(code: u8) -> Self {
        match code {
            0x01 => Self::IllegalFunction,
            0x02 => Self::IllegalDataAddress,
            0x03 => Self::IllegalDataValue,
            0x04 => Self::ServerDeviceFailure,
            0x05 => Self::Acknowledge,
            0x06 => Self::ServerDeviceBusy,
            other => Self::Other(other),
        }
    }
    /// The exception code byte.
    pub fn code(self) -> u8 {
        match self {
            Self::IllegalFunction => 0x01,
            Self::IllegalDataAddress => 0x02,
            Self::IllegalDataValue => 0x03,
            Self::ServerDeviceFailure => 0x04,
            Self::Acknowledge => 0x05,
            Self::ServerDeviceBusy => 0x06,
            Self::Other(c) => c,
        }
    }
}

/// Why bytes are not a usable frame, or a response does not answer its request.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("Modbus frame too short: {got} bytes, need {needed}")]
    Short { needed: usize, got: usize },
    #[error("Modbus frame CRC mismatch: frame says 0x{received:04X}, bytes give 0x{computed:04X}")]
    BadCrc { received: u16, computed: u16 },
    #[error("Modbus frame is {got} bytes, its header implies {expected}")]
    LengthMismatch { expected: usize, got: usize },
    #[error("Modbus function 0x{0:02X} is not supported by this codec")]
    UnsupportedFunction(u8),
    #[error("Modbus register count {0} is outside 1..={MAX_REGISTERS}")]
    RegisterCount(usize),
    #[error("Modbus response from unit {got}, request went to unit {expected}")]
    WrongUnit { expected: u8, got: u8 },
    #[error("Modbus response has function 0x{got:02X}, request had 0x{expected:02X}")]
    WrongFunction { expected: u8, got: u8 },
    #[error("Modbus response does not echo the request: {0}")]
    Mismatch(&'static str),
    #[error("Modbus exception 0x{:02X} ({code:?}) to function 0x{function:02X}", code.code())]
    Exception { function: u8, code: ExceptionCode },
}

/// Appends the CRC to `buf` (capacity is checked by the callers' sizes).
fn finish(mut buf: FrameBuf) -> FrameBuf {
    let crc = crc16(&buf);
    // The callers never build more than MAX_FRAME_LEN - 2 bytes before the CRC.
    let _ = buf.extend_from_slice(&crc.to_le_bytes());
    buf
}

/// Checks the CRC trailer and returns the bytes before it.
fn check_crc(frame: &[u8]) -> Result<&[u8], FrameError> {
    if frame.len() < 4 {
        return Err(FrameError::Short { needed: 4, got: frame.len() });
    }
    let (body, trailer) = frame.split_at(frame.len() - 2);
    let received = u16::from_le_bytes([trailer[0], trailer[1]]);
    let computed = crc16(body);
    if received != computed {
        return Err(FrameError::BadCrc { received, computed });
    }
    Ok(body)
}

fn be16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

fn check_count(count: usize) -> Result<(), FrameError> {
    if count == 0 || count > MAX_REGISTERS {
        return Err(FrameError::RegisterCount(count));
    }
    Ok(())
}

/// A request of this subset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// FC03 or FC04: read `count` registers from `address`.
    Read { unit: u8, function: ReadFunction, address: u16, count: u16 },
    /// FC16: write `values` from `address`.
    WriteMultiple { unit: u8, address: u16, values: Registers },
}

/// Which read function: the 2F-85 answers both with its status registers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadFunction {
    /// FC03
    Holding,
    /// FC04
    Input,
}

impl ReadFunction {
    fn function(self) -> Function {
        match self {
            Self::Holding => Function::ReadHolding,
            Self::Input => Function::ReadInput,
        }
    }
}

impl Request {
    /// A read request (`count` in 1..=[`MAX_REGISTERS`]).
    pub fn read(unit: u8, function: ReadFunction, address: u16, count: u16) -> Result<Self, FrameError> {
        check_count(usize::from(count))?;
        Ok(Self::Read { unit, function, address, count })
    }

    /// A write-multiple request (1..=[`MAX_REGISTERS`] values).
    pub fn write_multiple(unit: u8, address: u16, values: &[u16]) -> Result<Self, FrameError> {
        check_count(values.len())?;
        let values = Registers::from_slice(values).map_err(|_| FrameError::RegisterCount(values.len()))?;
        Ok(Self::WriteMultiple { unit, address, values })
    }

    /// The unit id it is addressed to.
    pub fn unit(&self) -> u8 {
        match self {
            Self::Read { unit, .. } | Self::WriteMultiple { unit, .. } => *unit,
        }
    }

    /// Its function.
    pub fn function(&self) -> Function {
        match self {
            Self::Read { function, .. } => function.function(),
            Self::WriteMultiple { .. } => Function::WriteMultiple,
        }
    }

    /// The RTU frame, CRC included.
    pub fn encode(&self) -> FrameBuf {
        let mut b = FrameBuf::new();
        // At most 7 + 2 * MAX_REGISTERS bytes before the CRC: always fits.
        let _ = b.push(self.unit());
        let _ = b.push(self.function().code());
        match self {
            Self::Read { address, count, .. } => {
                let _ = b.extend_from_slice(&address.to_be_bytes());
                let _ = b.extend_from_slice(&count.to_be_bytes());
            }
            Self::WriteMultiple { address, values, .. } => {
                let _ = b.extend_from_slice(&address.to_be_bytes());
                let _ = b.extend_from_slice(&(values.len() as u16).to_be_bytes());
                let _ = b.push((values.len() * 2) as u8);
                for v in values {
                    let _ = b.extend_from_slice(&v.to_be_bytes());
                }
            }
        }
        finish(b)
    }

    /// How long the request frame starting with `prefix` is, once enough of it is known
    /// (`Ok(None)`: read more bytes first). For servers reading a byte stream.
    pub fn frame_len(prefix: &[u8]) -> Result<Option<usize>, FrameError> {
        if prefix.len() < 2 {
            return Ok(None);
        }
        match Function::from_code(prefix[1]) {
            Some(Function::ReadHolding | Function::ReadInput) => Ok(Some(8)),
            Some(Function::WriteMultiple) => Ok(prefix.get(6).map(|&n| 9 + usize::from(n))),
            None => Err(FrameError::UnsupportedFunction(prefix[1])),
        }
    }

    /// Parses one complete request frame (server side).
    pub fn decode(frame: &[u8]) -> Result<Self, FrameError> {
        let expected = Self::frame_len(frame)?.ok_or(FrameError::Short { needed: 8, got: frame.len() })?;
        if frame.len() < expected {
            return Err(FrameError::Short { needed: expected, got: frame.len() });
        }
        if frame.len() != expected {
            return Err(FrameError::LengthMismatch { expected, got: frame.len() });
        }
        let body = check_crc(frame)?;
        let (unit, address) = (body[0], be16(body, 2));
        match Function::from_code(body[1]) {
            Some(Function::ReadHolding) => Self::read(unit, ReadFunction::Holding, address, be16(body, 4)),
            Some(Function::ReadInput) => Self::read(unit, ReadFunction::Input, address, be16(body, 4)),
            Some(Function::WriteMultiple) => {
                let count = usize::from(be16(body, 4));
                let bytes = usize::from(body[6]);
                if bytes != 2 * count {
                    return Err(FrameError::LengthMismatch { expected: 2 * count, got: bytes });
                }
                check_count(count)?;
                let mut values = Registers::new();
                for i in 0..count {
                    let _ = values.push(be16(body, 7 + 2 * i));
                }
                Ok(Self::WriteMultiple { unit, address, values })
            }
            None => Err(FrameError::UnsupportedFunction(body[1])),
        }
    }
}

/// A response of this subset (exceptions decode into [`FrameError::Exception`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Response {
    /// FC03/FC04 answer: the registers read.
    Read { unit: u8, function: ReadFunction, values: Registers },
    /// FC16 answer: the echo of address and count.
    WriteMultiple { unit: u8, address: u16, count: u16 },
}

impl Response {
    /// The RTU frame, CRC included.
    pub fn encode(&self) -> FrameBuf {
        let mut b = FrameBuf::new();
        match self {
            Self::Read { unit, function, values } => {
                let _ = b.push(*unit);
                let _ = b.push(function.function().code());
                let _ = b.push((values.len() * 2) as u8);
                for v in values {
                    let _ = b.extend_from_slice(&v.to_be_bytes());
                }
            }
            Self::WriteMultiple { unit, address, count } => {
                let _ = b.push(*unit);
                let _ = b.push(Function::WriteMultiple.code());
                let _ = b.extend_from_slice(&address.to_be_bytes());
                let _ = b.extend_from_slice(&count.to_be_bytes());
            }
        }
        finish(b)
    }

    /// An exception response frame: `unit, function | 0x80, code, CRC`.
    pub fn encode_exception(unit: u8, function: u8, code: ExceptionCode) -> FrameBuf {
        let mut b = FrameBuf::new();
        let _ = b.extend_from_slice(&[unit, function | 0x80, code.code()]);
        finish(b)
    }

    /// How long the response frame starting with `prefix` is, once enough of it is known
    /// (`Ok(None)`: read more bytes first). For clients reading a byte stream.
    pub fn frame_len(prefix: &[u8]) -> Result<Option<usize>, FrameError> {
        if prefix.len() < 2 {
            return Ok(None);
        }
        let fc = prefix[1];
        if fc & 0x80 != 0 {
            return Ok(Some(5));
        }
        match Function::from_code(fc) {
            Some(Function::ReadHolding | Function::ReadInput) => Ok(prefix.get(2).map(|&n| 5 + usize::from(n))),
            Some(Function::WriteMultiple) => Ok(Some(8)),
            None => Err(FrameError::UnsupportedFunction(fc)),
        }
    }

    /// Parses one complete response frame: a typed response, or the device's exception
    /// as [`FrameError::Exception`].
    pub fn decode(frame: &[u8]) -> Result<Self, FrameError> {
        let expected = Self::frame_len(frame)?.ok_or(FrameError::Short { needed: 5, got: frame.len() })?;
        if frame.len() < expected {
            return Err(FrameError::Short { needed: expected, got: frame.len() });
        }
        if frame.len() != expected {
            return Err(FrameError::LengthMismatch { expected, got: frame.len() });
        }
        let body = check_crc(frame)?;
        let (unit, fc) = (body[0], body[1]);
        if fc & 0x80 != 0 {
            return Err(FrameError::Exception { function: fc & 0x7F, code: ExceptionCode::from_code(body[2]) });
        }
        match Function::from_code(fc) {
            Some(f @ (Function::ReadHolding | Function::ReadInput)) => {
                let bytes = usize::from(body[2]);
                if bytes % 2 != 0 {
                    return Err(FrameError::LengthMismatch { expected: bytes + 1, got: bytes });
                }
                check_count(bytes / 2)?;
                let mut values = Registers::new();
                for i in 0..bytes / 2 {
                    let _ = values.push(be16(body, 3 + 2 * i));
                }
                let function = if f == Function::ReadHolding { ReadFunction::Holding } else { ReadFunction::Input };
                Ok(Self::Read { unit, function, values })
            }
            Some(Function::WriteMultiple) => {
                Ok(Self::WriteMultiple { unit, address: be16(body, 2), count: be16(body, 4) })
            }
            None => Err(FrameError::UnsupportedFunction(fc)),
        }
    }

    /// Parses a response frame and checks it answers `request` (same unit, function,
    /// address/count echo or register count).
    pub fn decode_for(frame: &[u8], request: &Request) -> Result<Self, FrameError> {
        // The unit and function are checked before the exception is reported, so an
        // exception from another unit reads as the wrong unit.
        if frame.len() >= 2 {
            if frame[0] != request.unit() {
                // Still reject a corrupted frame as corrupted rather than misaddressed.
                check_crc(frame)?;
                return Err(FrameError::WrongUnit { expected: request.unit(), got: frame[0] });
            }
            if frame[1] & 0x7F != request.function().code() {
                check_crc(frame)?;
                return Err(FrameError::WrongFunction { expected: request.function().code(), got: frame[1] });
            }
        }
        let response = Self::decode(frame)?;
        response.answers(request)?;
        Ok(response)
    }

    /// Checks this response answers `request`.
    pub fn answers(&self, request: &Request) -> Result<(), FrameError> {
        match (self, request) {
            (Self::Read { unit, function, values }, Request::Read { unit: ru, function: rf, count, .. }) => {
                if unit != ru {
                    return Err(FrameError::WrongUnit { expected: *ru, got: *unit });
                }
                if function != rf {
                    return Err(FrameError::WrongFunction {
                        expected: rf.function().code(),
                        got: function.function().code(),
                    });
                }
                if values.len() != usize::from(*count) {
                    return Err(FrameError::Mismatch("register count read"));
                }
                Ok(())
            }
            (
                Self::WriteMultiple { unit, address, count },
                Request::WriteMultiple { unit: ru, address: ra, values },
            ) => {
                if unit != ru {
                    return Err(FrameError::WrongUnit { expected: *ru, got: *unit });
                }
                if address != ra || usize::from(*count) != values.len() {
                    return Err(FrameError::Mismatch("address or count written"));
                }
                Ok(())
            }
            _ => Err(FrameError::WrongFunction {
                expected: request.function().code(),
                got: match self {
                    Self::Read { function, .. } => function.function().code(),
                    Self::WriteMultiple { .. } => Function::WriteMultiple.code(),
                },
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> std::vec::Vec<u8> {
        s.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    #[test]
    fn crc_vectors() {
        // The catalogue check value of CRC-16/MODBUS.
        assert_eq!(crc16(b"123456789"), 0x4B37);
        // The manual's poll frame: 30 0F on the wire is CRC 0x0F30.
        assert_eq!(crc16(&hex("09 04 07 D0 00 01")), 0x0F30);
        assert_eq!(crc16(&hex("09 10 03 E8 00 03")), 0x3001);
    }

    #[test]
    fn manual_request_frames_byte_for_byte() {
        let clear = Request::write_multiple(9, 0x03E8, &[0x0000, 0x0000, 0x0000]).unwrap();
        assert_eq!(clear.encode().as_slice(), hex("09 10 03 E8 00 03 06 00 00 00 00 00 00 73 30"));
        let activate = Request::write_multiple(9, 0x03E8, &[0x0100, 0x0000, 0x0000]).unwrap();
        assert_eq!(activate.encode().as_slice(), hex("09 10 03 E8 00 03 06 01 00 00 00 00 00 72 E1"));
        let poll = Request::read(9, ReadFunction::Input, 0x07D0, 1).unwrap();
        assert_eq!(poll.encode().as_slice(), hex("09 04 07 D0 00 01 30 0F"));
        let close = Request::write_multiple(9, 0x03E8, &[0x0900, 0x00FF, 0xFFFF]).unwrap();
        assert_eq!(close.encode().as_slice(), hex("09 10 03 E8 00 03 06 09 00 00 FF FF FF 42 29"));
        let open = Request::write_multiple(9, 0x03E8, &[0x0900, 0x0000, 0xFFFF]).unwrap();
        assert_eq!(open.encode().as_slice(), hex("09 10 03 E8 00 03 06 09 00 00 00 FF FF 72 19"));
        let poll3 = Request::read(9, ReadFunction::Input, 0x07D0, 3).unwrap();
        assert_eq!(poll3.encode().as_slice(), hex("09 04 07 D0 00 03 B1 CE"));
        // Decoding gives the requests back.
        for r in [clear, activate, poll, close, open, poll3] {
            assert_eq!(Request::decode(&r.encode()).unwrap(), r);
        }
    }

    #[test]
    fn manual_response_frames() {
        let write = Request::write_multiple(9, 0x03E8, &[0x0900, 0x00FF, 0xFFFF]).unwrap();
        let ack = hex("09 10 03 E8 00 03 01 30");
        let r = Response::decode_for(&ack, &write).unwrap();
        assert_eq!(r, Response::WriteMultiple { unit: 9, address: 0x03E8, count: 3 });
        assert_eq!(r.encode().as_slice(), ack);

        let poll = Request::read(9, ReadFunction::Input, 0x07D0, 1).unwrap();
        for (frame, reg) in [("09 04 02 11 00 54 A1", 0x1100), ("09 04 02 31 00 4D 61", 0x3100)] {
            let r = Response::decode_for(&hex(frame), &poll).unwrap();
            assert_eq!(
                r,
                Response::Read {
                    unit: 9,
                    function: ReadFunction::Input,
                    values: Registers::from_slice(&[reg]).unwrap()
                }
            );
            assert_eq!(r.encode().as_slice(), hex(frame));
        }
        let poll3 = Request::read(9, ReadFunction::Input, 0x07D0, 3).unwrap();
        for (frame, regs) in [
            ("09 04 06 39 00 00 00 BB 10 71 06", [0x3900, 0x0000, 0xBB10]),
            ("09 04 06 B9 00 00 FF BD 00 5C 9A", [0xB900, 0x00FF, 0xBD00]),
            ("09 04 06 F9 00 00 00 0D 00 17 AA", [0xF900, 0x0000, 0x0D00]),
        ] {
            let r = Response::decode_for(&hex(frame), &poll3).unwrap();
            assert_eq!(
                r,
                Response::Read {
                    unit: 9,
                    function: ReadFunction::Input,
                    values: Registers::from_slice(&regs).unwrap()
                }
            );
        }
        // FC03 answers (the Hand-E/2F manual's holding-register variant).
        let poll03 = Request::read(9, ReadFunction::Holding, 0x07D0, 1).unwrap();
        assert_eq!(poll03.encode().as_slice(), hex("09 03 07 D0 00 01 85 CF"));
        assert!(Response::decode_for(&hex("09 03 02 31 00 4C 15"), &poll03).is_ok());
    }

    #[test]
    fn typed_errors() {
        let poll = Request::read(9, ReadFunction::Input, 0x07D0, 1).unwrap();
        let mut bad = hex("09 04 02 31 00 4D 61");
        bad[3] ^= 0x01;
        assert!(matches!(Response::decode_for(&bad, &poll), Err(FrameError::BadCrc { .. })));
        assert_eq!(Response::decode_for(&hex("09 04 02 31"), &poll), Err(FrameError::Short { needed: 7, got: 4 }));
        let mut long = hex("09 04 02 31 00 4D 61");
        long.push(0);
        assert_eq!(Response::decode(&long), Err(FrameError::LengthMismatch { expected: 7, got: 8 }));
        // Another unit, another function (valid CRCs).
        let other_unit =
            Response::Read { unit: 8, function: ReadFunction::Input, values: Registers::from_slice(&[0]).unwrap() };
        assert_eq!(
            Response::decode_for(&other_unit.encode(), &poll),
            Err(FrameError::WrongUnit { expected: 9, got: 8 })
        );
        let ack = hex("09 10 03 E8 00 03 01 30");
        assert_eq!(Response::decode_for(&ack, &poll), Err(FrameError::WrongFunction { expected: 4, got: 0x10 }));
        // Two registers back for one asked.
        let two =
            Response::Read { unit: 9, function: ReadFunction::Input, values: Registers::from_slice(&[0, 0]).unwrap() };
        assert!(matches!(Response::decode_for(&two.encode(), &poll), Err(FrameError::Mismatch(_))));
        // Exception: illegal data address.
        let exc = Response::encode_exception(9, 0x04, ExceptionCode::IllegalDataAddress);
        assert_eq!(
            Response::decode_for(&exc, &poll),
            Err(FrameError::Exception { function: 0x04, code: ExceptionCode::IllegalDataAddress })
        );
        assert_eq!(Response::decode(&hex("09 2B 00 00 00")), Err(FrameError::UnsupportedFunction(0x2B)));
        assert_eq!(Request::write_multiple(9, 0, &[]), Err(FrameError::RegisterCount(0)));
        assert_eq!(Request::read(9, ReadFunction::Input, 0, 17), Err(FrameError::RegisterCount(17)));
    }

    proptest::proptest! {
        #[test]
        fn requests_and_responses_round_trip(
            unit in 0u8..=247,
            address in proptest::prelude::any::<u16>(),
            values in proptest::collection::vec(proptest::prelude::any::<u16>(), 1..=MAX_REGISTERS),
        ) {
            let write = Request::write_multiple(unit, address, &values).unwrap();
            proptest::prop_assert_eq!(Request::decode(&write.encode()).unwrap(), write.clone());
            let ack = Response::WriteMultiple { unit, address, count: values.len() as u16 };
            proptest::prop_assert_eq!(Response::decode_for(&ack.encode(), &write).unwrap(), ack);
            let read = Request::read(unit, ReadFunction::Input, address, values.len() as u16).unwrap();
            proptest::prop_assert_eq!(Request::decode(&read.encode()).unwrap(), read.clone());
            let answer = Response::Read { unit, function: ReadFunction::Input, values: Registers::from_slice(&values).unwrap() };
            proptest::prop_assert_eq!(Response::decode_for(&answer.encode(), &read).unwrap(), answer);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..64)) {
            let poll = Request::read(9, ReadFunction::Input, 0x07D0, 3).unwrap();
            let _ = Response::decode_for(&bytes, &poll);
            let _ = Request::decode(&bytes);
            let _ = Response::frame_len(&bytes);
        }
    }

    #[test]
    fn frame_len_from_prefix() {
        assert_eq!(Request::frame_len(&[9]), Ok(None));
        assert_eq!(Request::frame_len(&[9, 4]), Ok(Some(8)));
        assert_eq!(Request::frame_len(&[9, 0x10, 3, 0xE8, 0, 3]), Ok(None));
        assert_eq!(Request::frame_len(&[9, 0x10, 3, 0xE8, 0, 3, 6]), Ok(Some(15)));
        assert_eq!(Response::frame_len(&[9, 0x84]), Ok(Some(5)));
        assert_eq!(Response::frame_len(&[9, 4, 6]), Ok(Some(11)));
        assert_eq!(Response::frame_len(&[9, 0x10]), Ok(Some(8)));
    }
}
