//! TCP server ports over the LAN9118 and smoltcp, as the embedded-io byte streams the app
//! polls: the board's robot bus (SLCAN text) and host link, served the way the native board
//! serves them (`firmware/boards/native/src/tcp.rs`): one peer per port, accepted when it
//! connects, dropped when it closes; a second host is sent a refusal and closed, a second bus
//! peer is reset; the first is never disturbed.
//!
//! QEMU's user-mode network (`-nic user,model=lan9118,hostfwd=...`) forwards host loopback
//! ports to these ports of the guest at [`GUEST_IP`], so `critter-sim --channel socket://...`
//! and `critter --link tcp://...` reach the emulated board exactly as the native one.
//!
//! All sockets live in one [`NetStack`] behind a `RefCell`, shared by the ports; every buffer
//! is given by the caller (statics), nothing is allocated.

use core::cell::RefCell;
use core::convert::Infallible;

use smoltcp::iface::{Config, Interface, SocketHandle, SocketSet, SocketStorage};
use smoltcp::phy::{Device, TxToken};
use smoltcp::socket::tcp::{self, State};
use smoltcp::time::Instant;
use smoltcp::wire::{
    ArpOperation, ArpPacket, ArpRepr, EthernetAddress, EthernetFrame, EthernetProtocol,
    EthernetRepr, IpCidr, Ipv4Address, Ipv4Cidr,
};

use crate::lan9118::Lan9118;

/// The guest's address in QEMU's user-mode network (its built-in DHCP would give the same).
pub const GUEST_IP: Ipv4Address = Ipv4Address::new(10, 0, 2, 15);
/// QEMU user-mode network's gateway (the host side).
pub const GATEWAY_IP: Ipv4Address = Ipv4Address::new(10, 0, 2, 2);
/// The guest port of the host link (run-qemu.sh forwards the host's port to it).
pub const HOST_LINK_PORT: u16 = 7000;
/// The guest port of the robot bus.
pub const BUS_PORT: u16 = 7001;

/// How long a write waits for a peer that does not read before its bytes are dropped, as on
/// the native board and as a UART would lose them: a stalled host must not stall the loop.
const WRITE_PATIENCE_MS: u64 = 200;

/// How often the board announces its address (a gratuitous ARP), in milliseconds.
const ANNOUNCE_EVERY_MS: u64 = 1000;

/// Sockets in the stack: the robot bus, the host link, the host link's refuser.
pub const SOCKETS: usize = 3;

/// The interface, the device and the sockets.
pub struct NetStack<'a> {
    iface: Interface,
    device: Lan9118,
    sockets: SocketSet<'a>,
    now_ms: fn() -> u64,
    last_announce_ms: Option<u64>,
    /// Interface polls so far.
    pub polls: u32,
}

impl<'a> NetStack<'a> {
    /// The interface at [`GUEST_IP`]/24 with [`GATEWAY_IP`] as its route, over `device`;
    /// `seed` varies TCP's initial sequence numbers from boot to boot.
    pub fn new(
        mut device: Lan9118,
        storage: &'a mut [SocketStorage<'a>; SOCKETS],
        seed: u64,
        now_ms: fn() -> u64,
    ) -> Self {
        let mut config = Config::new(EthernetAddress(device.mac()).into());
        config.random_seed = seed;
        let now = Instant::from_millis(now_ms() as i64);
        let mut iface = Interface::new(config, &mut device, now);
        iface.update_ip_addrs(|addrs| {
            // The vector holds IFACE_MAX_ADDR_COUNT (at least 1) addresses; it is empty here.
            let _ = addrs.push(IpCidr::Ipv4(Ipv4Cidr::new(GUEST_IP, 24)));
        });
        // One route in an empty table always fits.
        let _ = iface.routes_mut().add_default_ipv4_route(GATEWAY_IP);
        Self {
            iface,
            device,
            sockets: SocketSet::new(&mut storage[..]),
            now_ms,
            last_announce_ms: None,
            polls: 0,
        }
    }

    /// Tells the network which MAC address has [`GUEST_IP`] (a gratuitous ARP request). QEMU's
    /// user network forwards a host connection as a SYN it can only send once it knows that
    /// address; without the announcement, a SYN that arrives before the board answered an ARP
    /// waits for its retransmission, seconds later.
    fn announce(&mut self, now: Instant) {
        let mac = EthernetAddress(self.device.mac());
        let arp = ArpRepr::EthernetIpv4 {
            operation: ArpOperation::Request,
            source_hardware_addr: mac,
            source_protocol_addr: GUEST_IP,
            target_hardware_addr: EthernetAddress([0; 6]),
            target_protocol_addr: GUEST_IP,
        };
        let eth = EthernetRepr {
            src_addr: mac,
            dst_addr: EthernetAddress::BROADCAST,
            ethertype: EthernetProtocol::Arp,
        };
        let len = eth.buffer_len() + arp.buffer_len();
        if let Some(tx) = self.device.transmit(now) {
            tx.consume(len, |buf| {
                let mut frame = EthernetFrame::new_unchecked(buf);
                eth.emit(&mut frame);
                arp.emit(&mut ArpPacket::new_unchecked(frame.payload_mut()));
            });
        }
    }

    /// Moves frames both ways: received ones into their sockets, queued data and ACKs out;
    /// announces the board's address at the first poll and every second.
    pub fn poll(&mut self) {
        let now_ms = (self.now_ms)();
        let now = Instant::from_millis(now_ms as i64);
        self.polls = self.polls.wrapping_add(1);
        if self
            .last_announce_ms
            .is_none_or(|last| now_ms.saturating_sub(last) >= ANNOUNCE_EVERY_MS)
        {
            self.last_announce_ms = Some(now_ms);
            self.announce(now);
        }
        self.iface.poll(now, &mut self.device, &mut self.sockets);
    }

    /// Sends what the sockets hold to send, without looking at received frames: after a pass
    /// that wrote, so that its answers leave in that turn of the loop rather than the next.
    pub fn send(&mut self) {
        let now = Instant::from_millis((self.now_ms)() as i64);
        self.iface
            .poll_egress(now, &mut self.device, &mut self.sockets);
    }

    /// Sleeps until a frame arrives or the next SysTick (at most 1 ms), when the loop has
    /// nothing to do: the emulator then gives its host CPU to the peers.
    pub fn sleep(&mut self) {
        self.device.sleep_until_frame();
    }

    /// The device's counters.
    pub fn device_stats(&self) -> crate::lan9118::Stats {
        self.device.stats
    }

    fn add_socket(&mut self, rx: &'a mut [u8], tx: &'a mut [u8]) -> SocketHandle {
        let mut socket = tcp::Socket::new(
            tcp::SocketBuffer::new(&mut rx[..]),
            tcp::SocketBuffer::new(&mut tx[..]),
        );
        // Lockstep sends one short reply per tick: it must leave at once, not wait for an ACK.
        socket.set_nagle_enabled(false);
        self.sockets.add(socket)
    }

    fn socket(&mut self, handle: SocketHandle) -> &mut tcp::Socket<'a> {
        self.sockets.get_mut::<tcp::Socket>(handle)
    }
}

/// Listens again once the previous connection is over; closes our side once the peer closed
/// and its last bytes were read.
fn relisten(socket: &mut tcp::Socket, port: u16) {
    match socket.state() {
        // A second listen on one socket cannot fail; a port of 0 is never passed.
        State::Closed => {
            let _ = socket.listen(port);
        }
        State::CloseWait if socket.recv_queue() == 0 => socket.close(),
        // Both sides closed: no need to wait out TIME-WAIT before the next peer.
        State::TimeWait => socket.abort(),
        _ => {}
    }
}

/// One TCP server port carrying a byte stream, one peer at a time.
pub struct TcpPort<'s, 'a> {
    stack: &'s RefCell<NetStack<'a>>,
    handle: SocketHandle,
    port: u16,
    connected: bool,
    /// Peers accepted so far.
    pub connections: u32,
    /// Bytes dropped because the peer did not take them in time.
    pub bytes_dropped: u64,
}

impl<'s, 'a> TcpPort<'s, 'a> {
    /// A socket listening on `port` with the given receive and send buffers.
    pub fn listen(
        stack: &'s RefCell<NetStack<'a>>,
        port: u16,
        rx: &'a mut [u8],
        tx: &'a mut [u8],
    ) -> Self {
        let handle = stack.borrow_mut().add_socket(rx, tx);
        let mut port = Self {
            stack,
            handle,
            port,
            connected: false,
            connections: 0,
            bytes_dropped: 0,
        };
        port.maintain();
        port
    }

    /// Call after each [`NetStack::poll`]: listens again after a peer left; returns true on
    /// a new peer (the app then starts that stream afresh, as the native board does).
    pub fn maintain(&mut self) -> bool {
        let mut stack = self.stack.borrow_mut();
        let socket = stack.socket(self.handle);
        relisten(socket, self.port);
        let connected = socket.may_send();
        let new_peer = connected && !self.connected;
        self.connected = connected;
        if new_peer {
            self.connections += 1;
        }
        new_peer
    }

    /// Whether a peer is connected.
    pub fn is_connected(&self) -> bool {
        self.connected
    }
}

impl embedded_io::ErrorType for TcpPort<'_, '_> {
    type Error = Infallible;
}

impl embedded_io::ReadReady for TcpPort<'_, '_> {
    fn read_ready(&mut self) -> Result<bool, Infallible> {
        let mut stack = self.stack.borrow_mut();
        Ok(stack.socket(self.handle).can_recv())
    }
}

impl embedded_io::Read for TcpPort<'_, '_> {
    /// Serves received bytes; while there are none, polls the network until some arrive, as
    /// embedded-io's blocking read requires (the app reads only after `read_ready`).
    fn read(&mut self, out: &mut [u8]) -> Result<usize, Infallible> {
        if out.is_empty() {
            return Ok(0);
        }
        loop {
            let mut stack = self.stack.borrow_mut();
            // recv_slice fails only once the peer's data is over (a closed stream).
            if let Ok(n @ 1..) = stack.socket(self.handle).recv_slice(out) {
                return Ok(n);
            }
            stack.poll();
            drop(stack);
            self.maintain();
        }
    }
}

impl critter_app::bus_port::ReadInPlace for TcpPort<'_, '_> {
    /// The received bytes where they lie in the socket's buffer (its contiguous part); more
    /// may follow them in place while they are all the bytes received and the peer can
    /// still send.
    fn read_in_place(
        &mut self,
        take: impl FnOnce(&[u8], bool) -> usize,
    ) -> Result<usize, Infallible> {
        let mut stack = self.stack.borrow_mut();
        let socket = stack.socket(self.handle);
        let received = socket.recv_queue();
        if received == 0 {
            return Ok(0);
        }
        let peer_sends = matches!(
            socket.state(),
            State::Established | State::FinWait1 | State::FinWait2
        );
        // recv fails only once the peer's data is over (a closed stream).
        let taken = socket.recv(|bytes| {
            let more_follow = peer_sends && bytes.len() == received;
            let n = take(bytes, more_follow).min(bytes.len());
            (n, n)
        });
        Ok(taken.unwrap_or(0))
    }
}

impl embedded_io::Write for TcpPort<'_, '_> {
    /// Queues everything for the peer, polling the network while the send buffer is full;
    /// with no peer the bytes go nowhere, as on an unplugged UART.
    fn write(&mut self, data: &[u8]) -> Result<usize, Infallible> {
        let mut sent = 0;
        let mut waiting_since: Option<u64> = None;
        let mut stack = self.stack.borrow_mut();
        while sent < data.len() {
            let socket = stack.socket(self.handle);
            if !socket.may_send() {
                return Ok(data.len());
            }
            match socket.send_slice(&data[sent..]) {
                Ok(n) => sent += n,
                Err(_) => return Ok(data.len()),
            }
            if sent == data.len() {
                break;
            }
            let now = (stack.now_ms)();
            let since = *waiting_since.get_or_insert(now);
            if now.saturating_sub(since) > WRITE_PATIENCE_MS {
                self.bytes_dropped += (data.len() - sent) as u64;
                break;
            }
            stack.poll();
        }
        Ok(data.len())
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}

impl embedded_io::WriteReady for TcpPort<'_, '_> {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        let mut stack = self.stack.borrow_mut();
        Ok(stack.socket(self.handle).can_send())
    }
}

/// A second listener on a busy port: it takes the connection the port's own socket cannot,
/// sends it `message` and closes it (the host link's `Error(LinkBusy)` frame).
pub struct Refuser<'s, 'a> {
    stack: &'s RefCell<NetStack<'a>>,
    handle: SocketHandle,
    port: u16,
    message: &'a [u8],
    answered: bool,
    /// Peers refused so far.
    pub refused: u32,
}

impl<'s, 'a> Refuser<'s, 'a> {
    /// Listens on `port` behind the port's own socket, which must have been made first (an
    /// incoming connection goes to the first listening socket of the stack).
    pub fn listen(
        stack: &'s RefCell<NetStack<'a>>,
        port: u16,
        message: &'a [u8],
        rx: &'a mut [u8],
        tx: &'a mut [u8],
    ) -> Self {
        let handle = stack.borrow_mut().add_socket(rx, tx);
        let mut refuser = Self {
            stack,
            handle,
            port,
            message,
            answered: false,
            refused: 0,
        };
        refuser.maintain();
        refuser
    }

    /// Call after each [`NetStack::poll`]: answers and closes a newcomer, listens again.
    pub fn maintain(&mut self) {
        let mut stack = self.stack.borrow_mut();
        let socket = stack.socket(self.handle);
        match socket.state() {
            State::Established | State::CloseWait if !self.answered => {
                // The send buffer is sized for the message; what the peer sends is ignored.
                let _ = socket.send_slice(self.message);
                socket.close();
                self.answered = true;
                self.refused += 1;
            }
            State::Closed => {
                let _ = socket.listen(self.port);
                self.answered = false;
            }
            State::TimeWait => socket.abort(),
            _ => {
                // Whatever the newcomer sends is discarded, so that its FIN is not held up.
                while let Ok(1..) = socket.recv(|b| (b.len(), b.len())) {}
            }
        }
    }
}
