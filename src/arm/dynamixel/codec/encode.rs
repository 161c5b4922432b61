//! Building instruction and status packets: a stuffing [`FrameBuilder`] and one function per
//! instruction.

use core::fmt;

use super::crc::crc16;
use super::{inst, BROADCAST_ID, HEADER, MAX_ID, MAX_PACKET};

/// Why a packet could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("packet too long: more than {MAX_PACKET} bytes on the wire")]
    TooLong,
    #[error("id {0} is not a valid id (0-252, or 254 for broadcast)")]
    BadId(u8),
    #[error("servo {id}: {got} data bytes, the packet declares {want}")]
    DataLength { id: u8, got: usize, want: usize },
}

/// One encoded packet in a fixed buffer.
#[derive(Clone)]
pub struct Frame {
    buf: [u8; MAX_PACKET],
    len: usize,
}

impl Frame {
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame(")?;
        for b in self.as_bytes() {
            write!(f, "{b:02X}")?;
        }
        write!(f, ")")
    }
}

/// Builds one packet, stuffing the parameters as they are pushed.
pub struct FrameBuilder {
    frame: Frame,
    /// How much of `FF FF FD` the last unstuffed bytes match (0..=2).
    matched: u8,
    overflow: bool,
}

impl FrameBuilder {
    /// Start a packet to (or, for a status packet, from) `id`.
    pub fn new(id: u8, instruction: u8) -> Result<Self, EncodeError> {
        if id > MAX_ID && id != BROADCAST_ID {
            return Err(EncodeError::BadId(id));
        }
        let mut buf = [0u8; MAX_PACKET];
        buf[..4].copy_from_slice(&HEADER);
        buf[4] = id;
        buf[7] = instruction;
        Ok(Self {
            frame: Frame { buf, len: 8 },
            matched: 0,
            overflow: false,
        })
    }

    fn raw(&mut self, b: u8) {
        // Two bytes stay free for the CRC.
        if self.frame.len + 2 >= MAX_PACKET {
            self.overflow = true;
            return;
        }
        self.frame.buf[self.frame.len] = b;
        self.frame.len += 1;
    }

    /// Push one parameter byte.
    pub fn u8(&mut self, b: u8) -> &mut Self {
        self.raw(b);
        self.matched = match (self.matched, b) {
            (_, 0xFF) => (self.matched + 1).min(2),
            (2, 0xFD) => {
                self.raw(0xFD);
                0
            }
            _ => 0,
        };
        self
    }
    pub fn u16(&mut self, v: u16) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }
    pub fn bytes(&mut self, data: &[u8]) -> &mut Self {
        for &b in data {
            self.u8(b);
        }
        self
    }

    /// Fill in the length and the CRC.
    pub fn finish(&mut self) -> Result<Frame, EncodeError> {
        if self.overflow {
            return Err(EncodeError::TooLong);
        }
        let len = (self.frame.len - 7 + 2) as u16;
        self.frame.buf[5..7].copy_from_slice(&len.to_le_bytes());
        let crc = crc16(&self.frame.buf[..self.frame.len]);
        let n = self.frame.len;
        self.frame.buf[n..n + 2].copy_from_slice(&crc.to_le_bytes());
        self.frame.len += 2;
        Ok(self.frame.clone())
    }
}

/// Any packet: `params` unstuffed (for a status packet, ERR first).
pub fn encode(id: u8, instruction: u8, params: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, instruction)?.bytes(params).finish()
}

pub fn ping(id: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::PING, &[])
}

/// READ `len` bytes from `address`.
pub fn read(id: u8, address: u16, len: u16) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::READ)?
        .u16(address)
        .u16(len)
        .finish()
}

/// WRITE `data` at `address`.
pub fn write(id: u8, address: u16, data: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::WRITE)?
        .u16(address)
        .bytes(data)
        .finish()
}

/// REG_WRITE `data` at `address` (applied on ACTION).
pub fn reg_write(id: u8, address: u16, data: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::REG_WRITE)?
        .u16(address)
        .bytes(data)
        .finish()
}

pub fn action(id: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::ACTION, &[])
}

/// FACTORY_RESET; `option` 0xFF resets all, 0x01 all but the id, 0x02 all but id and baud.
pub fn factory_reset(id: u8, option: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::FACTORY_RESET, &[option])
}

pub fn reboot(id: u8) -> Result<Frame, EncodeError> {
    encode(id, inst::REBOOT, &[])
}

/// CLEAR with its parameters (0x01 + "DXL" clears the multi-turn position).
pub fn clear(id: u8, params: &[u8]) -> Result<Frame, EncodeError> {
    encode(id, inst::CLEAR, params)
}

/// SYNC_READ `len` bytes from `address` of every servo in `ids` (they answer in this order).
pub fn sync_read(address: u16, len: u16, ids: &[u8]) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::SYNC_READ)?;
    b.u16(address).u16(len);
    for &id in ids {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        b.u8(id);
    }
    b.finish()
}

/// SYNC_WRITE `len` bytes at `address`: one `(id, data)` per servo, each `data` `len` long.
pub fn sync_write<'a>(
    address: u16,
    len: u16,
    entries: impl IntoIterator<Item = (u8, &'a [u8])>,
) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::SYNC_WRITE)?;
    b.u16(address).u16(len);
    for (id, data) in entries {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        if data.len() != len as usize {
            return Err(EncodeError::DataLength {
                id,
                got: data.len(),
                want: len as usize,
            });
        }
        b.u8(id).bytes(data);
    }
    b.finish()
}

/// BULK_READ: one `(id, address, len)` per servo.
pub fn bulk_read(entries: &[(u8, u16, u16)]) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::BULK_READ)?;
    for &(id, address, len) in entries {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        b.u8(id).u16(address).u16(len);
    }
    b.finish()
}

/// BULK_WRITE: one `(id, address, data)` per servo.
pub fn bulk_write<'a>(
    entries: impl IntoIterator<Item = (u8, u16, &'a [u8])>,
) -> Result<Frame, EncodeError> {
    let mut b = FrameBuilder::new(BROADCAST_ID, inst::BULK_WRITE)?;
    for (id, address, data) in entries {
        if id > MAX_ID {
            return Err(EncodeError::BadId(id));
        }
        b.u8(id).u16(address).u16(data.len() as u16).bytes(data);
    }
    b.finish()
}

/// A status packet from `id` with the ERR byte and the data.
pub fn status(id: u8, err: u8, data: &[u8]) -> Result<Frame, EncodeError> {
    FrameBuilder::new(id, inst::STATUS)?
        .u8(err)
        .bytes(data)
        .finish()
}
