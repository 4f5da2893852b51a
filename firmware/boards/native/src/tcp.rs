//! A listening TCP port as an embedded-io byte stream: one peer at a time, accepted when it
//! connects, dropped when it closes; nothing ever blocks on input. While a peer is connected,
//! a second one is refused (sent the port's refusal bytes, if any, and closed): the first is
//! never disturbed.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};

/// A TCP server port carrying one byte stream (the host link or the robot bus as SLCAN).
pub struct TcpPort {
    listener: TcpListener,
    stream: Option<TcpStream>,
    buf: Box<[u8; 4096]>,
    start: usize,
    end: usize,
    /// Peers accepted so far.
    pub connections: u32,
    /// Peers refused because another was connected.
    pub refused: u32,
    /// What a refused peer is sent before its connection is closed.
    refusal: Vec<u8>,
    /// Bytes dropped because the peer did not read them in time.
    pub bytes_dropped: u64,
}

/// How long a write waits for a peer that does not read before the bytes are dropped, as a
/// UART would lose them: a stalled host must not stall the robot's loop.
const WRITE_PATIENCE: std::time::Duration = std::time::Duration::from_millis(200);

impl TcpPort {
    /// Listens on `addr` (e.g. `127.0.0.1:7000`); a peer refused while another is connected
    /// is sent `refusal` (the host link: an Error frame; the bus: nothing).
    pub fn bind(addr: SocketAddr, refusal: Vec<u8>) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        Ok(Self {
            listener,
            stream: None,
            buf: Box::new([0; 4096]),
            start: 0,
            end: 0,
            connections: 0,
            refused: 0,
            refusal,
            bytes_dropped: 0,
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    pub fn is_connected(&self) -> bool {
        self.stream.is_some()
    }

    /// Whether the connected peer is still there: a peer that closed is noticed here even
    /// before the next read, so that a host reconnecting after a crash is not refused.
    fn peer_alive(&mut self) -> bool {
        let Some(stream) = self.stream.as_mut() else {
            return false;
        };
        let mut probe = [0u8; 1];
        match stream.peek(&mut probe) {
            Ok(0) => {
                // Closed; bytes already buffered are still served by the next reads.
                self.stream = None;
                false
            }
            Ok(_) => true,
            Err(e) => e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted,
        }
    }

    /// Accepts a waiting peer when none is connected; while one is, a newcomer is refused
    /// (sent the refusal bytes and closed). Returns true on a new peer.
    pub fn accept(&mut self) -> bool {
        match self.listener.accept() {
            Ok((mut stream, _)) if self.peer_alive() => {
                self.refused += 1;
                if !self.refusal.is_empty() {
                    // A short write to a fresh socket fits its send buffer: it does not block.
                    let _ = stream.write_all(&self.refusal);
                }
                let _ = stream.shutdown(std::net::Shutdown::Both);
                false
            }
            Ok((stream, _)) => {
                if stream.set_nonblocking(true).is_err() {
                    return false;
                }
                let _ = stream.set_nodelay(true);
                self.stream = Some(stream);
                self.start = 0;
                self.end = 0;
                self.connections += 1;
                true
            }
            Err(_) => false,
        }
    }

    /// Waits until the peer sent something or `timeout` passed (without taking the bytes):
    /// the idle loop blocks here instead of spinning, and wakes the moment a frame arrives.
    pub fn wait_readable(&mut self, timeout: std::time::Duration) {
        if self.start < self.end {
            return;
        }
        let Some(stream) = self.stream.as_mut() else {
            std::thread::sleep(timeout);
            return;
        };
        let mut probe = [0u8; 1];
        if stream.set_nonblocking(false).is_ok() && stream.set_read_timeout(Some(timeout)).is_ok() {
            let _ = stream.peek(&mut probe);
        }
        let _ = stream.set_nonblocking(true);
    }

    fn fill(&mut self) {
        if self.start < self.end {
            return;
        }
        self.start = 0;
        self.end = 0;
        let Some(stream) = self.stream.as_mut() else {
            return;
        };
        match stream.read(&mut self.buf[..]) {
            Ok(0) => self.stream = None,
            Ok(n) => self.end = n,
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {}
            Err(_) => self.stream = None,
        }
    }
}

impl embedded_io::ErrorType for TcpPort {
    type Error = std::convert::Infallible;
}

impl embedded_io::ReadReady for TcpPort {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        self.fill();
        Ok(self.start < self.end)
    }
}

impl embedded_io::Read for TcpPort {
    /// Serves buffered bytes; waits (briefly sleeping) while none are there and a peer is.
    fn read(&mut self, out: &mut [u8]) -> Result<usize, Self::Error> {
        if out.is_empty() {
            return Ok(0);
        }
        loop {
            self.fill();
            if self.start < self.end {
                let n = out.len().min(self.end - self.start);
                out[..n].copy_from_slice(&self.buf[self.start..self.start + n]);
                self.start += n;
                return Ok(n);
            }
            if self.stream.is_none() && !self.accept() {
                std::thread::sleep(std::time::Duration::from_millis(1));
            } else {
                std::thread::yield_now();
            }
        }
    }
}

impl embedded_io::Write for TcpPort {
    /// Writes everything to the peer; with no peer the bytes go nowhere, as on an unplugged
    /// UART.
    fn write(&mut self, data: &[u8]) -> Result<usize, Self::Error> {
        let mut sent = 0;
        let mut waiting_since: Option<std::time::Instant> = None;
        while sent < data.len() {
            let Some(stream) = self.stream.as_mut() else {
                return Ok(data.len());
            };
            match stream.write(&data[sent..]) {
                Ok(0) => self.stream = None,
                Ok(n) => sent += n,
                Err(e)
                    if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted =>
                {
                    let since = *waiting_since.get_or_insert_with(std::time::Instant::now);
                    if since.elapsed() > WRITE_PATIENCE {
                        self.bytes_dropped += (data.len() - sent) as u64;
                        return Ok(data.len());
                    }
                    std::thread::sleep(std::time::Duration::from_micros(50));
                }
                Err(_) => self.stream = None,
            }
        }
        Ok(data.len())
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}
