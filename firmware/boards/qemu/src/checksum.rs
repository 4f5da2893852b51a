//! The Internet checksum (RFC 1071) of IPv4 headers and TCP segments, in the driver, where a
//! LAN9118's checksum offload puts it: the chip inserts the TCP checksum into a frame it sends
//! and checks the one of a frame it receives (TX_COE, RX_COE), which QEMU's model of it does
//! not do. smoltcp is told the device does both ([`crate::lan9118`]'s capabilities), so the
//! driver fills them in before a frame goes into the TX FIFO and drops a received frame whose
//! IPv4 header or TCP segment does not sum right.
//!
//! The sum runs over little-endian 32-bit words into a 64-bit accumulator: the one's-complement
//! sum is independent of byte order up to a final swap (RFC 1071 §2(B)), and a 32-bit word is
//! its two 16-bit halves modulo 2¹⁶ − 1, so folding the accumulator gives the sum of the
//! 16-bit words. That is a load and two adds a word, against a load, a swap and an add a
//! 16-bit word in smoltcp's portable loop.

/// Ethernet header bytes before the IPv4 header.
const ETHERNET_HEADER: usize = 14;
const ETHERTYPE_IPV4: [u8; 2] = [0x08, 0x00];
const PROTOCOL_TCP: u8 = 6;
/// Smallest IPv4 and TCP headers.
const IPV4_HEADER_MIN: usize = 20;
const TCP_HEADER_MIN: usize = 20;
/// Where the checksums sit in their headers.
const IPV4_CHECKSUM_AT: usize = 10;
const TCP_CHECKSUM_AT: usize = 16;

/// The bytes as 16-bit network-order words, summed into an unfolded accumulator (in the
/// byte-swapped domain; [`fold`] swaps back). An odd last byte is padded with zero, as RFC 1071
/// pads it.
fn sum(bytes: &[u8]) -> u64 {
    let word = |w: &[u8]| u64::from(u32::from_le_bytes([w[0], w[1], w[2], w[3]]));
    let mut acc = 0u64;
    let mut blocks = bytes.chunks_exact(16);
    for b in &mut blocks {
        acc += word(&b[0..4]) + word(&b[4..8]) + word(&b[8..12]) + word(&b[12..16]);
    }
    let mut words = blocks.remainder().chunks_exact(4);
    for w in &mut words {
        acc += word(w);
    }
    let rest = words.remainder();
    let mut last = [0u8; 4];
    last[..rest.len()].copy_from_slice(rest);
    acc + word(&last)
}

/// The accumulator folded into the 16-bit one's-complement sum, in network order.
fn fold(mut acc: u64) -> u16 {
    while acc >> 16 != 0 {
        acc = (acc & 0xFFFF) + (acc >> 16);
    }
    (acc as u16).swap_bytes()
}

/// The TCP pseudo-header's sum: source and destination addresses, protocol, segment length.
fn pseudo_header(ip: &[u8], segment_len: usize) -> u64 {
    sum(&ip[12..20])
        + u64::from(u16::from(PROTOCOL_TCP).swap_bytes())
        + u64::from((segment_len as u16).swap_bytes())
}

/// An IPv4 frame's header length and total length (both within the frame), if it is one.
fn ipv4(frame: &[u8]) -> Option<(usize, usize)> {
    let ip = frame.get(ETHERNET_HEADER..)?;
    if frame[12..14] != ETHERTYPE_IPV4 || ip.len() < IPV4_HEADER_MIN || ip[0] >> 4 != 4 {
        return None;
    }
    let header = usize::from(ip[0] & 0x0F) * 4;
    let total = usize::from(u16::from_be_bytes([ip[2], ip[3]]));
    (IPV4_HEADER_MIN <= header && header <= total && total <= ip.len()).then_some((header, total))
}

/// Whether an IPv4 packet carries a whole TCP segment (TCP, not a fragment, room for a header).
fn whole_tcp(ip: &[u8], header: usize, total: usize) -> bool {
    // Flags and fragment offset: MF (bit 13) or an offset means a fragment.
    let fragment = u16::from_be_bytes([ip[6], ip[7]]) & 0x3FFF != 0;
    ip[9] == PROTOCOL_TCP && !fragment && total - header >= TCP_HEADER_MIN
}

/// Fills in the IPv4 header checksum and, for a TCP segment, the TCP checksum of a frame
/// about to be sent. Other frames (ARP) are left as they are.
pub fn fill(frame: &mut [u8]) {
    let Some((header, total)) = ipv4(frame) else {
        return;
    };
    let ip = &mut frame[ETHERNET_HEADER..ETHERNET_HEADER + total];
    ip[IPV4_CHECKSUM_AT..IPV4_CHECKSUM_AT + 2].fill(0);
    let c = !fold(sum(&ip[..header]));
    ip[IPV4_CHECKSUM_AT..IPV4_CHECKSUM_AT + 2].copy_from_slice(&c.to_be_bytes());
    if whole_tcp(ip, header, total) {
        let at = header + TCP_CHECKSUM_AT;
        ip[at..at + 2].fill(0);
        let c = !fold(sum(&ip[header..total]) + pseudo_header(ip, total - header));
        ip[at..at + 2].copy_from_slice(&c.to_be_bytes());
    }
}

/// Whether a received frame's IPv4 header and TCP segment (if it is one) sum right. Frames that
/// are not IPv4, or whose lengths do not hold together, are passed on for smoltcp to judge.
pub fn verify(frame: &[u8]) -> bool {
    let Some((header, total)) = ipv4(frame) else {
        return true;
    };
    let ip = &frame[ETHERNET_HEADER..ETHERNET_HEADER + total];
    if fold(sum(&ip[..header])) != 0xFFFF {
        return false;
    }
    !whole_tcp(ip, header, total)
        || fold(sum(&ip[header..total]) + pseudo_header(ip, total - header)) == 0xFFFF
}
