//! The Unix-domain-socket baseline: the same messages over a
//! `std::os::unix::net::UnixStream`, length-prefixed (a native-endian
//! `u32` byte count, then the message's used bytes: header, scalars and the
//! `count` used entries, [`Payload::used_len`]), read with blocking reads
//! into a reused, zeroed `Box<T>`, validated like an iceoryx2 sample.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::time::Duration;

use transport::now_ns;

use crate::payload::{PING_STAGE, PONG_STAGE, Payload};

/// A message end of a socket: a send buffer and a receive buffer.
pub struct Link<T: Payload> {
    stream: UnixStream,
    buf: Box<T>,
}

impl<T: Payload> Link<T> {
    /// Wraps a connected stream (10 s read timeout: a dead peer fails the
    /// run instead of hanging it).
    pub fn new(stream: UnixStream) -> Result<Self, String> {
        stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .map_err(|e| e.to_string())?;
        Ok(Link {
            stream,
            buf: bytemuck::zeroed_box(),
        })
    }

    /// Stamps `stage`'s `publish_ns` into the buffer and writes its used
    /// bytes, length first.
    fn write_buf(&mut self, stage: ipc_types::Stage) -> Result<(), String> {
        self.buf.header_mut().stamp_mut(stage).publish_ns = now_ns();
        let n = self.buf.used_len();
        let len = (n as u32).to_ne_bytes();
        self.stream.write_all(&len).map_err(|e| e.to_string())?;
        self.stream
            .write_all(&bytemuck::bytes_of(&*self.buf)[..n])
            .map_err(|e| e.to_string())
    }

    /// Reads one message into the buffer; returns the time the last byte
    /// was read (before validation, as `Received::received_ns`), then
    /// validates it.
    fn read_buf(&mut self) -> Result<Option<u64>, String> {
        let mut len = [0u8; 4];
        match self.stream.read_exact(&mut len) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) => return Err(format!("socket read: {e}")),
        }
        let n = u32::from_ne_bytes(len) as usize;
        if n > std::mem::size_of::<T>() {
            return Err(format!(
                "socket message of {n} bytes > {}",
                std::mem::size_of::<T>()
            ));
        }
        self.stream
            .read_exact(&mut bytemuck::bytes_of_mut(&mut *self.buf)[..n])
            .map_err(|e| format!("socket read: {e}"))?;
        let at = now_ns();
        self.buf.validate().map_err(|e| e.to_string())?;
        Ok(Some(at))
    }

    /// Ping: fills the buffer for `tick` and sends it.
    pub fn send(&mut self, tick: u64, entries: usize) -> Result<(), String> {
        // Zeroed like an iceoryx2 loan so that stale entries of a previous
        // echo never matter (only the used prefix is sent anyway).
        let n = self.buf.used_len();
        bytemuck::bytes_of_mut(&mut *self.buf)[..n].fill(0);
        self.buf.fill(tick, entries);
        self.write_buf(PING_STAGE)
    }

    /// Ping: receives the echo of `tick`; returns the hop, ns.
    pub fn receive(&mut self, tick: u64) -> Result<u64, String> {
        let at = self.read_buf()?.ok_or("socket closed by the echo")?;
        let h = self.buf.header();
        if h.tick != tick {
            return Err(format!("echo of tick {} instead of {tick}", h.tick));
        }
        Ok(at.saturating_sub(h.stamp(PONG_STAGE).publish_ns))
    }

    /// Echo: receives one message and sends it back. `Ok(false)` at the
    /// end of the stream.
    pub fn echo_one(&mut self) -> Result<bool, String> {
        if self.read_buf()?.is_none() {
            return Ok(false);
        }
        self.write_buf(PONG_STAGE)?;
        Ok(true)
    }
}
