//! The RTDE protocol-version-2 package codec: the 3-byte header (big-endian `u16` size that
//! counts the header, then the `u8` type), every package type in both directions as a typed
//! [`Package`] borrowing from the caller's buffer, and [`Framer`], which cuts a byte stream
//! into packages in a fixed buffer.
//!
//! | type | byte | client → controller | controller → client |
//! |---|---|---|---|
//! | `V` request protocol version | 86 | `u16` version | `u8` accepted |
//! | `v` get URControl version | 118 | — | `u32` major, minor, bugfix, build |
//! | `M` text message | 77 | `u8` len + message, `u8` len + source, `u8` level | same |
//! | `O` setup outputs | 79 | `f64` frequency + names `a,b,c` | `u8` recipe id + types |
//! | `I` setup inputs | 73 | names | `u8` recipe id + types |
//! | `S` start | 83 | — | `u8` accepted |
//! | `P` pause | 80 | — | `u8` accepted |
//! | `U` data | 85 | `u8` recipe id + packed values | same |
//!
//! The same type byte means different payloads in the two directions, so decoding takes the
//! [`Direction`]. Decoding checks the header's size against the bytes it was given and the
//! payload's length against the type: a truncated, oversized or unknown package is a typed
//! [`PackageError`], never a panic.

/// Bytes of the package header.
pub const HEADER_LEN: usize = 3;
/// Largest package this codec accepts or builds (the controller's own limit is the `u16`
/// size; recipes of the cell are far below 1 kB, the longest name list about 1.2 kB).
pub const MAX_PACKAGE_LEN: usize = 4096;
/// The RTDE protocol version this codec speaks.
pub const PROTOCOL_VERSION: u16 = 2;

/// Why bytes are not a package, or a package does not fit a buffer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PackageError {
    #[error("RTDE package truncated: {got} bytes, need {needed}")]
    Truncated { needed: usize, got: usize },
    #[error("RTDE package header says {size} bytes, less than its own 3-byte header")]
    SizeBelowHeader { size: usize },
    #[error("RTDE package of {size} bytes exceeds this codec's limit of {MAX_PACKAGE_LEN}")]
    Oversized { size: usize },
    #[error("RTDE package header says {declared} bytes, {got} were given")]
    SizeMismatch { declared: usize, got: usize },
    #[error("RTDE package type 0x{0:02X} is not a protocol-version-2 package type")]
    UnknownType(u8),
    #[error("RTDE '{kind}' package payload is {got} bytes, must be {expected}")]
    PayloadLength { kind: char, expected: &'static str, got: usize },
    #[error("RTDE '{kind}' package text is not UTF-8")]
    NotUtf8 { kind: char },
    #[error("RTDE '{kind}' package's accepted byte is {value}, must be 0 or 1")]
    NotABoolean { kind: char, value: u8 },
    #[error("RTDE text message field longer than 255 bytes ({0})")]
    TextTooLong(usize),
    #[error("buffer of {capacity} bytes cannot hold a {needed}-byte RTDE package")]
    BufferTooSmall { needed: usize, capacity: usize },
}

/// The package types of protocol version 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PackageType {
    /// `V` 86
    RequestProtocolVersion,
    /// `v` 118
    GetUrControlVersion,
    /// `M` 77
    TextMessage,
    /// `U` 85
    Data,
    /// `O` 79
    SetupOutputs,
    /// `I` 73
    SetupInputs,
    /// `S` 83
    Start,
    /// `P` 80
    Pause,
}

impl PackageType {
    /// The type byte.
    pub const fn byte(self) -> u8 {
        match self {
            Self::RequestProtocolVersion => b'V',
            Self::GetUrControlVersion => b'v',
            Self::TextMessage => b'M',
            Self::Data => b'U',
            Self::SetupOutputs => b'O',
            Self::SetupInputs => b'I',
            Self::Start => b'S',
            Self::Pause => b'P',
        }
    }
    /// From the type byte.
    pub fn from_byte(b: u8) -> Result<Self, PackageError> {
        Ok(match b {
            b'V' => Self::RequestProtocolVersion,
            b'v' => Self::GetUrControlVersion,
            b'M' => Self::TextMessage,
            b'U' => Self::Data,
            b'O' => Self::SetupOutputs,
            b'I' => Self::SetupInputs,
            b'S' => Self::Start,
            b'P' => Self::Pause,
            other => return Err(PackageError::UnknownType(other)),
        })
    }
}

/// Which side sent a package (the payload of a type differs between the two).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    ClientToController,
    ControllerToClient,
}

/// A parsed package header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Bytes of the whole package, header included.
    pub size: usize,
    pub kind: PackageType,
}

impl Header {
    /// Parses the header at the start of `bytes` (which may hold more than one package).
    pub fn parse(bytes: &[u8]) -> Result<Self, PackageError> {
        if bytes.len() < HEADER_LEN {
            return Err(PackageError::Truncated { needed: HEADER_LEN, got: bytes.len() });
        }
        let size = usize::from(u16::from_be_bytes([bytes[0], bytes[1]]));
        if size < HEADER_LEN {
            return Err(PackageError::SizeBelowHeader { size });
        }
        if size > MAX_PACKAGE_LEN {
            return Err(PackageError::Oversized { size });
        }
        Ok(Self { size, kind: PackageType::from_byte(bytes[2])? })
    }
}

/// The URControl version (`v` answer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

impl ControllerVersion {
    /// CB-series controllers (major < 5) stream at most 125 Hz; e-Series 500 Hz.
    pub fn max_frequency_hz(&self) -> f64 {
        if self.major < 5 { 125.0 } else { 500.0 }
    }
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}.{}", self.major, self.minor, self.bugfix, self.build)
    }
}

/// The level of a text message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageLevel {
    /// 0
    Exception,
    /// 1
    Error,
    /// 2
    Warning,
    /// 3
    Info,
    /// Any other level byte.
    Other(u8),
}

impl MessageLevel {
    /// From the level byte.
    pub fn from_byte(b: u8) -> Self {
        match b {
            0 => Self::Exception,
            1 => Self::Error,
            2 => Self::Warning,
            3 => Self::Info,
            other => Self::Other(other),
        }
    }
    /// The level byte.
    pub fn byte(self) -> u8 {
        match self {
            Self::Exception => 0,
            Self::Error => 1,
            Self::Warning => 2,
            Self::Info => 3,
            Self::Other(b) => b,
        }
    }
}

/// One RTDE package; text and data borrow from the buffer it was decoded from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Package<'a> {
    /// `V` from the client.
    RequestProtocolVersion { version: u16 },
    /// `V` from the controller.
    ProtocolVersionAnswer { accepted: bool },
    /// `v` from the client.
    GetUrControlVersion,
    /// `v` from the controller.
    UrControlVersion(ControllerVersion),
    /// `M` either way.
    TextMessage { message: &'a str, source: &'a str, level: MessageLevel },
    /// `O` from the client: frequency and comma-separated variable names.
    SetupOutputs { frequency_hz: f64, names: &'a str },
    /// `O` from the controller: recipe id and comma-separated types (or `NOT_FOUND`).
    SetupOutputsAnswer { recipe_id: u8, types: &'a str },
    /// `I` from the client: comma-separated variable names.
    SetupInputs { names: &'a str },
    /// `I` from the controller: recipe id and comma-separated types (or `IN_USE`, `NOT_FOUND`).
    SetupInputsAnswer { recipe_id: u8, types: &'a str },
    /// `S` from the client.
    Start,
    /// `S` from the controller.
    StartAnswer { accepted: bool },
    /// `P` from the client.
    Pause,
    /// `P` from the controller.
    PauseAnswer { accepted: bool },
    /// `U` either way: the recipe id and its packed values.
    Data { recipe_id: u8, payload: &'a [u8] },
}

fn text(kind: PackageType, b: &[u8]) -> Result<&str, PackageError> {
    std::str::from_utf8(b).map_err(|_| PackageError::NotUtf8 { kind: char::from(kind.byte()) })
}

fn exact(kind: PackageType, payload: &[u8], n: usize, expected: &'static str) -> Result<(), PackageError> {
    if payload.len() == n {
        Ok(())
    } else {
        Err(PackageError::PayloadLength { kind: char::from(kind.byte()), expected, got: payload.len() })
    }
}

fn at_least(kind: PackageType, payload: &[u8], n: usize, expected: &'static str) -> Result<(), PackageError> {
    if payload.len() >= n {
        Ok(())
    } else {
        Err(PackageError::PayloadLength { kind: char::from(kind.byte()), expected, got: payload.len() })
    }
}

/// The guide's `u8` booleans: 1 success, 0 failure; anything else is a corrupt stream.
fn boolean(kind: PackageType, b: u8) -> Result<bool, PackageError> {
    match b {
        0 => Ok(false),
        1 => Ok(true),
        value => Err(PackageError::NotABoolean { kind: char::from(kind.byte()), value }),
    }
}

fn be_u32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

impl<'a> Package<'a> {
    /// The package's type.
    pub fn kind(&self) -> PackageType {
        match self {
            Self::RequestProtocolVersion { .. } | Self::ProtocolVersionAnswer { .. } => {
                PackageType::RequestProtocolVersion
            }
            Self::GetUrControlVersion | Self::UrControlVersion(_) => PackageType::GetUrControlVersion,
            Self::TextMessage { .. } => PackageType::TextMessage,
            Self::SetupOutputs { .. } | Self::SetupOutputsAnswer { .. } => PackageType::SetupOutputs,
            Self::SetupInputs { .. } | Self::SetupInputsAnswer { .. } => PackageType::SetupInputs,
            Self::Start | Self::StartAnswer { .. } => PackageType::Start,
            Self::Pause | Self::PauseAnswer { .. } => PackageType::Pause,
            Self::Data { .. } => PackageType::Data,
        }
    }

    /// Decodes exactly one package: `bytes` must be the whole package, header included.
    pub fn decode(bytes: &'a [u8], direction: Direction) -> Result<Self, PackageError> {
        let header = Header::parse(bytes)?;
        if header.size != bytes.len() {
            if header.size > bytes.len() {
                return Err(PackageError::Truncated { needed: header.size, got: bytes.len() });
            }
            return Err(PackageError::SizeMismatch { declared: header.size, got: bytes.len() });
        }
        let p = &bytes[HEADER_LEN..];
        let kind = header.kind;
        let from_client = direction == Direction::ClientToController;
        Ok(match kind {
            PackageType::RequestProtocolVersion if from_client => {
                exact(kind, p, 2, "2 (u16 version)")?;
                Self::RequestProtocolVersion { version: u16::from_be_bytes([p[0], p[1]]) }
            }
            PackageType::RequestProtocolVersion => {
                exact(kind, p, 1, "1 (u8 accepted)")?;
                Self::ProtocolVersionAnswer { accepted: boolean(kind, p[0])? }
            }
            PackageType::GetUrControlVersion if from_client => {
                exact(kind, p, 0, "0")?;
                Self::GetUrControlVersion
            }
            PackageType::GetUrControlVersion => {
                exact(kind, p, 16, "16 (4 x u32)")?;
                Self::UrControlVersion(ControllerVersion {
                    major: be_u32(p, 0),
                    minor: be_u32(p, 4),
                    bugfix: be_u32(p, 8),
                    build: be_u32(p, 12),
                })
            }
            PackageType::TextMessage => {
                at_least(kind, p, 3, "at least 3 (two lengths and a level)")?;
                let m_len = usize::from(p[0]);
                at_least(kind, p, 1 + m_len + 1, "as its message length implies")?;
                let s_len = usize::from(p[1 + m_len]);
                exact(kind, p, 1 + m_len + 1 + s_len + 1, "as its message and source lengths imply")?;
                Self::TextMessage {
                    message: text(kind, &p[1..1 + m_len])?,
                    source: text(kind, &p[2 + m_len..2 + m_len + s_len])?,
                    level: MessageLevel::from_byte(p[2 + m_len + s_len]),
                }
            }
            PackageType::SetupOutputs if from_client => {
                at_least(kind, p, 8, "at least 8 (f64 frequency)")?;
                let mut f = [0u8; 8];
                f.copy_from_slice(&p[..8]);
                Self::SetupOutputs { frequency_hz: f64::from_be_bytes(f), names: text(kind, &p[8..])? }
            }
            PackageType::SetupOutputs => {
                at_least(kind, p, 1, "at least 1 (u8 recipe id)")?;
                Self::SetupOutputsAnswer { recipe_id: p[0], types: text(kind, &p[1..])? }
            }
            PackageType::SetupInputs if from_client => Self::SetupInputs { names: text(kind, p)? },
            PackageType::SetupInputs => {
                at_least(kind, p, 1, "at least 1 (u8 recipe id)")?;
                Self::SetupInputsAnswer { recipe_id: p[0], types: text(kind, &p[1..])? }
            }
            PackageType::Start if from_client => {
                exact(kind, p, 0, "0")?;
                Self::Start
            }
            PackageType::Start => {
                exact(kind, p, 1, "1 (u8 accepted)")?;
                Self::StartAnswer { accepted: boolean(kind, p[0])? }
            }
            PackageType::Pause if from_client => {
                exact(kind, p, 0, "0")?;
                Self::Pause
            }
            PackageType::Pause => {
                exact(kind, p, 1, "1 (u8 accepted)")?;
                Self::PauseAnswer { accepted: boolean(kind, p[0])? }
            }
            PackageType::Data => {
                at_least(kind, p, 1, "at least 1 (u8 recipe id)")?;
                Self::Data { recipe_id: p[0], payload: &p[1..] }
            }
        })
    }

    /// Encodes the package into `buf`; returns its length.
    pub fn encode(&self, buf: &mut [u8]) -> Result<usize, PackageError> {
        let mut w = Writer::new(buf, self.kind())?;
        match *self {
            Self::RequestProtocolVersion { version } => w.put(&version.to_be_bytes())?,
            Self::ProtocolVersionAnswer { accepted }
            | Self::StartAnswer { accepted }
            | Self::PauseAnswer { accepted } => w.put(&[u8::from(accepted)])?,
            Self::GetUrControlVersion | Self::Start | Self::Pause => {}
            Self::UrControlVersion(v) => {
                for x in [v.major, v.minor, v.bugfix, v.build] {
                    w.put(&x.to_be_bytes())?;
                }
            }
            Self::TextMessage { message, source, level } => {
                for field in [message, source] {
                    let len = u8::try_from(field.len()).map_err(|_| PackageError::TextTooLong(field.len()))?;
                    w.put(&[len])?;
                    w.put(field.as_bytes())?;
                }
                w.put(&[level.byte()])?;
            }
            Self::SetupOutputs { frequency_hz, names } => {
                w.put(&frequency_hz.to_be_bytes())?;
                w.put(names.as_bytes())?;
            }
            Self::SetupOutputsAnswer { recipe_id, types } | Self::SetupInputsAnswer { recipe_id, types } => {
                w.put(&[recipe_id])?;
                w.put(types.as_bytes())?;
            }
            Self::SetupInputs { names } => w.put(names.as_bytes())?,
            Self::Data { recipe_id, payload } => {
                w.put(&[recipe_id])?;
                w.put(payload)?;
            }
        }
        w.finish()
    }
}

/// Builds one package in a caller's buffer: the header, then payload pieces, then
/// [`Writer::finish`] writes the size. Used for data packages packed value by value.
pub struct Writer<'b> {
    buf: &'b mut [u8],
    len: usize,
}

impl<'b> Writer<'b> {
    /// Starts a package of `kind` in `buf`.
    pub fn new(buf: &'b mut [u8], kind: PackageType) -> Result<Self, PackageError> {
        if buf.len() < HEADER_LEN {
            return Err(PackageError::BufferTooSmall { needed: HEADER_LEN, capacity: buf.len() });
        }
        buf[2] = kind.byte();
        Ok(Self { buf, len: HEADER_LEN })
    }
    /// Appends bytes.
    pub fn put(&mut self, bytes: &[u8]) -> Result<(), PackageError> {
        let end = self.len + bytes.len();
        let capacity = self.buf.len().min(MAX_PACKAGE_LEN);
        if end > capacity {
            return Err(PackageError::BufferTooSmall { needed: end, capacity });
        }
        self.buf[self.len..end].copy_from_slice(bytes);
        self.len = end;
        Ok(())
    }
    /// The unwritten rest of the buffer, for packing values in place; mark them with
    /// [`Writer::advance`].
    pub fn rest(&mut self) -> &mut [u8] {
        let capacity = self.buf.len().min(MAX_PACKAGE_LEN);
        &mut self.buf[self.len..capacity]
    }
    /// Counts `n` bytes written into [`Writer::rest`].
    pub fn advance(&mut self, n: usize) -> Result<(), PackageError> {
        let end = self.len + n;
        let capacity = self.buf.len().min(MAX_PACKAGE_LEN);
        if end > capacity {
            return Err(PackageError::BufferTooSmall { needed: end, capacity });
        }
        self.len = end;
        Ok(())
    }
    /// Writes the size into the header; returns the package length.
    pub fn finish(self) -> Result<usize, PackageError> {
        let size = u16::try_from(self.len).map_err(|_| PackageError::Oversized { size: self.len })?;
        self.buf[..2].copy_from_slice(&size.to_be_bytes());
        Ok(self.len)
    }
}

/// Cuts a byte stream into packages in a fixed buffer of [`MAX_PACKAGE_LEN`] bytes: fill it
/// with [`Framer::spare`] + [`Framer::filled`], take whole packages with [`Framer::next`],
/// release them with [`Framer::consume`]. No allocation after construction.
pub struct Framer {
    buf: Box<[u8; MAX_PACKAGE_LEN]>,
    len: usize,
}

impl Default for Framer {
    fn default() -> Self {
        Self::new()
    }
}

impl Framer {
    /// An empty framer (its buffer is allocated once, here).
    pub fn new() -> Self {
        Self { buf: Box::new([0u8; MAX_PACKAGE_LEN]), len: 0 }
    }
    /// The free space to read into.
    pub fn spare(&mut self) -> &mut [u8] {
        &mut self.buf[self.len..]
    }
    /// Counts `n` bytes read into [`Framer::spare`].
    pub fn filled(&mut self, n: usize) {
        self.len = (self.len + n).min(MAX_PACKAGE_LEN);
    }
    /// The length of the complete package at the front, if there is one; a bad header is an
    /// error (the stream cannot be resynchronised).
    pub fn next(&self) -> Result<Option<usize>, PackageError> {
        if self.len < HEADER_LEN {
            return Ok(None);
        }
        let header = Header::parse(&self.buf[..self.len])?;
        Ok((self.len >= header.size).then_some(header.size))
    }
    /// The first `n` buffered bytes (a package returned by [`Framer::next`]).
    pub fn package(&self, n: usize) -> &[u8] {
        &self.buf[..n.min(self.len)]
    }
    /// Drops the first `n` bytes.
    pub fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }
    /// Bytes buffered.
    pub fn buffered(&self) -> usize {
        self.len
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Direction::{ClientToController as C2R, ControllerToClient as R2C};

    fn enc(p: Package<'_>) -> Vec<u8> {
        let mut buf = [0u8; 256];
        let n = p.encode(&mut buf).expect("encodes");
        buf[..n].to_vec()
    }

    #[test]
    fn control_packages_byte_for_byte() {
        // V: size 5, 'V', u16 2.
        assert_eq!(enc(Package::RequestProtocolVersion { version: 2 }), [0x00, 0x05, 0x56, 0x00, 0x02]);
        assert_eq!(enc(Package::ProtocolVersionAnswer { accepted: true }), [0x00, 0x04, 0x56, 0x01]);
        assert_eq!(enc(Package::GetUrControlVersion), [0x00, 0x03, 0x76]);
        assert_eq!(
            enc(Package::UrControlVersion(ControllerVersion { major: 5, minor: 11, bugfix: 1, build: 108318 })),
            [0x00, 0x13, 0x76, 0, 0, 0, 5, 0, 0, 0, 11, 0, 0, 0, 1, 0x00, 0x01, 0xA7, 0x1E]
        );
        assert_eq!(enc(Package::Start), [0x00, 0x03, 0x53]);
        assert_eq!(enc(Package::StartAnswer { accepted: false }), [0x00, 0x04, 0x53, 0x00]);
        assert_eq!(enc(Package::Pause), [0x00, 0x03, 0x50]);
        // O: size 3 + 8 + 8 = 19; 500.0 = 0x407F400000000000.
        assert_eq!(
            enc(Package::SetupOutputs { frequency_hz: 500.0, names: "actual_q" }),
            [0x00, 0x13, 0x4F, 0x40, 0x7F, 0x40, 0, 0, 0, 0, 0, b'a', b'c', b't', b'u', b'a', b'l', b'_', b'q']
        );
        assert_eq!(
            enc(Package::SetupOutputsAnswer { recipe_id: 1, types: "DOUBLE" }),
            [0x00, 0x0A, 0x4F, 0x01, b'D', b'O', b'U', b'B', b'L', b'E']
        );
        assert_eq!(enc(Package::SetupInputs { names: "x" }), [0x00, 0x04, 0x49, b'x']);
        // M v2: size 3 + (1 + 2) + (1 + 3) + 1 = 11; len "hi", len "src", level 2.
        assert_eq!(
            enc(Package::TextMessage { message: "hi", source: "src", level: MessageLevel::Warning }),
            [0x00, 0x0B, 0x4D, 2, b'h', b'i', 3, b's', b'r', b'c', 2]
        );
        assert_eq!(enc(Package::Data { recipe_id: 2, payload: &[0xAB, 0xCD] }), [0x00, 0x06, 0x55, 0x02, 0xAB, 0xCD]);
    }

    #[test]
    fn packages_decode_in_their_direction() {
        let v = [0x00, 0x05, 0x56, 0x00, 0x02];
        assert_eq!(Package::decode(&v, C2R), Ok(Package::RequestProtocolVersion { version: 2 }));
        assert!(Package::decode(&v, R2C).is_err(), "the controller's V answer is one byte");
        assert_eq!(Package::decode(&[0, 4, 0x56, 1], R2C), Ok(Package::ProtocolVersionAnswer { accepted: true }));
        // Found by fuzzing (fuzz/rtde_packages): any non-zero byte used to read as accepted.
        assert_eq!(Package::decode(&[0, 4, 0x53, 51], R2C), Err(PackageError::NotABoolean { kind: 'S', value: 51 }));
        let o = enc(Package::SetupOutputs { frequency_hz: 125.0, names: "timestamp,actual_q" });
        assert_eq!(
            Package::decode(&o, C2R),
            Ok(Package::SetupOutputs { frequency_hz: 125.0, names: "timestamp,actual_q" })
        );
        assert_eq!(
            Package::decode(&o, R2C),
            Ok(Package::SetupOutputsAnswer { recipe_id: 0x40, types: std::str::from_utf8(&o[4..]).unwrap() })
        );
        let m = [0x00, 0x0B, 0x4D, 2, b'h', b'i', 3, b's', b'r', b'c', 1];
        assert_eq!(
            Package::decode(&m, R2C),
            Ok(Package::TextMessage { message: "hi", source: "src", level: MessageLevel::Error })
        );
        assert_eq!(Package::decode(&[0, 4, 0x55, 7], C2R), Ok(Package::Data { recipe_id: 7, payload: &[] }));
    }

    #[test]
    fn bad_packages_are_errors_never_panics() {
        assert_eq!(Header::parse(&[0, 5]), Err(PackageError::Truncated { needed: 3, got: 2 }));
        assert_eq!(Header::parse(&[0, 2, b'V']), Err(PackageError::SizeBelowHeader { size: 2 }));
        assert_eq!(Header::parse(&[0xFF, 0xFF, b'U']), Err(PackageError::Oversized { size: 65535 }));
        assert_eq!(Header::parse(&[0, 3, b'X']), Err(PackageError::UnknownType(b'X')));
        assert_eq!(Package::decode(&[0, 5, b'V', 0], C2R), Err(PackageError::Truncated { needed: 5, got: 4 }));
        assert_eq!(Package::decode(&[0, 4, b'V', 0, 2], C2R), Err(PackageError::SizeMismatch { declared: 4, got: 5 }));
        assert!(matches!(Package::decode(&[0, 4, b'v', 0], R2C), Err(PackageError::PayloadLength { kind: 'v', .. })));
        assert!(matches!(Package::decode(&[0, 3, b'U'], R2C), Err(PackageError::PayloadLength { kind: 'U', .. })));
        // A text message whose length byte runs past the package.
        assert!(matches!(Package::decode(&[0, 6, b'M', 9, b'a', 0], R2C), Err(PackageError::PayloadLength { .. })));
        assert_eq!(Package::decode(&[0, 5, b'I', 1, 0xFF], R2C), Err(PackageError::NotUtf8 { kind: 'I' }));
        let mut small = [0u8; 4];
        assert!(matches!(
            Package::SetupInputs { names: "abc" }.encode(&mut small),
            Err(PackageError::BufferTooSmall { needed: 6, capacity: 4 })
        ));
        let long = "x".repeat(256);
        assert_eq!(
            Package::TextMessage { message: &long, source: "", level: MessageLevel::Info }.encode(&mut [0u8; 600]),
            Err(PackageError::TextTooLong(256))
        );
        // Every prefix of a valid package decodes to an error, none panics.
        let o = enc(Package::SetupOutputs { frequency_hz: 500.0, names: "timestamp" });
        for n in 0..o.len() {
            assert!(Package::decode(&o[..n], C2R).is_err());
        }
    }

    #[test]
    fn framer_cuts_a_stream_into_packages() {
        let mut f = Framer::new();
        let mut stream = enc(Package::Start);
        stream.extend(enc(Package::Data { recipe_id: 1, payload: &[1, 2, 3] }));
        // Feed one byte at a time.
        let mut got = Vec::new();
        for b in stream {
            f.spare()[0] = b;
            f.filled(1);
            while let Some(n) = f.next().expect("valid stream") {
                got.push(Package::decode(f.package(n), C2R).expect("decodes").kind());
                f.consume(n);
            }
        }
        assert_eq!(got, [PackageType::Start, PackageType::Data]);
        assert_eq!(f.buffered(), 0);
        f.spare()[..3].copy_from_slice(&[0, 1, b'U']);
        f.filled(3);
        assert_eq!(f.next(), Err(PackageError::SizeBelowHeader { size: 1 }));
    }
}
