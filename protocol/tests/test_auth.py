"""Signed control in Python: accepted once; replay, flipped bit and unsigned refused and counted;
key files; and the signed-command client against a small robot stand-in."""

import socket
import threading

import pytest
from cobs import cobs

from critter_protocol import errors
from critter_protocol.auth import Key, Signer, Verifier, nack_reason, sign, unsigned_command
from critter_protocol.client import LinkClient, SocketTransport
from critter_protocol.link import (
    PROTOCOL_VERSION,
    FrameDecoder,
    crc32,
    decode_frame,
    encode_frame,
    hello_verdict,
)
from critter_protocol.messages import (
    Ack,
    Command,
    ControlDrop,
    Frame,
    Hello,
    HelloAck,
    HelloVerdict,
    Mode,
    ModeKind,
    Nack,
    NackReason,
    Parameter,
    SignedCommand,
    SignedControlDrop,
    Status,
    Version,
)

KEY_HEX = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f"
KEY = Key.parse(KEY_HEX)


def test_accepted_once_then_replay_refused():
    signer = Signer(KEY)
    verifier = Verifier(KEY)
    drop = signer.sign(ControlDrop.Wheels(commands=(21, -21, 0)))
    verifier.verify(drop)
    with pytest.raises(errors.ReplayedError):
        verifier.verify(drop)
    with pytest.raises(errors.ReplayedError):
        verifier.verify(sign(KEY, 0, ControlDrop.Action(action=1)))
    verifier.verify(signer.sign(ControlDrop.Action(action=2)))
    assert verifier.last_counter == 2
    assert (verifier.refusals.unsigned, verifier.refusals.bad_tag, verifier.refusals.replayed) == (
        0,
        0,
        2,
    )


def test_unsigned_and_wrong_key_refused():
    verifier = Verifier(KEY)
    with pytest.raises(errors.UnsignedError):
        verifier.verify(SignedControlDrop(counter=1, body=ControlDrop.Action(action=0), tag=None))
    with pytest.raises(errors.BadTagError):
        verifier.verify(sign(Key(bytes(32)), 2, ControlDrop.Action(action=0)))
    assert verifier.last_counter == 0
    assert verifier.refusals.unsigned == 1 and verifier.refusals.bad_tag == 1
    # Queries pass unsigned; state changes do not.
    verifier.verify_command(unsigned_command(Command.GetStatus()))
    with pytest.raises(errors.UnsignedError):
        verifier.verify_command(unsigned_command(Command.SetMode(mode=Mode.Learn())))
    assert nack_reason(errors.UnsignedError()) == NackReason.Unsigned
    assert nack_reason(errors.ReplayedError(1, 1)) == NackReason.Replayed
    assert nack_reason(errors.BadTagError()) == NackReason.BadTag


def test_every_flipped_bit_of_a_signed_command_is_refused():
    body = Command.SetParameter(
        parameter=Parameter.CalibrationRange(sensor=38, min=14592, max=15101)
    )
    wire = encode_frame(Frame(seq=3, message=sign(KEY, 77, body)))
    payload = cobs.decode(wire[1:-1])
    accepted = refused = 0
    for byte in range(2, len(payload) - 4):
        for bit in range(8):
            edited = bytearray(payload[:-4])
            edited[byte] ^= 1 << bit
            reframed = b"\x00" + cobs.encode(bytes(edited) + crc32(edited).to_bytes(4, "little"))
            try:
                message = decode_frame(reframed + b"\x00").message
            except errors.FrameError:
                continue
            if not isinstance(message, SignedCommand | SignedControlDrop):
                continue
            try:
                Verifier(KEY).verify(message)
                accepted += 1
            except errors.AuthError:
                refused += 1
    assert accepted == 0
    assert refused > 100
    Verifier(KEY).verify(decode_frame(wire).message)


def test_key_files(tmp_path):
    assert Key.parse(f"# robot 1\n\n{KEY_HEX}\n") == KEY
    assert repr(KEY) == "Key(..)"
    for text, fragment in [
        ("# nothing\n", "holds no key"),
        ("abcd", "4 hex digits"),
        (KEY_HEX[:62] + "zz", "position 62"),
        (f"{KEY_HEX}\n{KEY_HEX}", "more than one"),
    ]:
        with pytest.raises(errors.KeyFileError, match=fragment):
            Key.parse(text)
    path = tmp_path / "robot.key"
    path.write_text(KEY.to_file_text())
    assert Key.from_file(path) == KEY
    with pytest.raises(errors.KeyFileError, match="cannot read"):
        Key.from_file(tmp_path / "absent.key")


class RobotStandIn(threading.Thread):
    """Answers Hello, verifies commands, acks or nacks them: the firmware's contract in brief."""

    def __init__(self, sock, config_hash=0xC0FFEE):
        super().__init__(daemon=True)
        self.sock = sock
        self.verifier = Verifier(KEY, floor=40)
        self.config_hash = config_hash
        self.mode = ModeKind.Idle
        self.seq = 0

    def reply(self, message):
        self.seq += 1
        self.sock.sendall(encode_frame(Frame(seq=self.seq, message=message)))

    def run(self):
        decoder = FrameDecoder()
        while data := self.sock.recv(4096):
            for frame in decoder.feed(data):
                if isinstance(frame, errors.FrameError):
                    continue
                m = frame.message
                if isinstance(m, Hello):
                    self.reply(
                        HelloAck(
                            PROTOCOL_VERSION,
                            Version(0, 1, 0),
                            self.config_hash,
                            hello_verdict(m, self.config_hash),
                            self.verifier.last_counter,
                        )
                    )
                elif isinstance(m, SignedCommand):
                    try:
                        self.verifier.verify_command(m)
                    except errors.AuthError as e:
                        self.reply(Nack(frame.seq, nack_reason(e), None))
                        continue
                    if isinstance(m.body, Command.GetStatus):
                        self.reply(Status(self.mode, 0, 0, 0, 0, 2, 500, *([0] * 13), 500))
                    elif isinstance(m.body, Command.SetMode):
                        self.mode = ModeKind.Learning
                        self.reply(Ack(frame.seq))


@pytest.fixture
def linked():
    host_sock, robot_sock = socket.socketpair()
    robot = RobotStandIn(robot_sock)
    robot.start()
    client = LinkClient(SocketTransport(host_sock), KEY, timeout=2.0)
    yield client, robot
    host_sock.close()  # the stand-in reads end of stream and returns
    robot.join(timeout=5)
    robot_sock.close()


def test_client_signs_state_changes_and_continues_the_counter(linked):
    client, robot = linked
    ack = client.hello(expected_config_hash=0xC0FFEE)
    assert ack.verdict == HelloVerdict.Accepted and client.signer.counter == 40
    assert isinstance(client.command(Command.SetMode(mode=Mode.Learn())), Ack)
    assert client.signer.counter == 41
    status = client.command(Command.GetStatus())
    assert isinstance(status, Status) and status.mode == ModeKind.Learning
    # A replay of an old counter is refused by the robot with a Nack, raised as NackError.
    client.signer.counter = 10
    with pytest.raises(errors.NackError, match="Replayed"):
        client.command(Command.SetMode(mode=Mode.Stop()))
    assert robot.verifier.refusals.replayed == 1


def test_client_refuses_a_configuration_mismatch(linked):
    client, _ = linked
    with pytest.raises(errors.HandshakeError, match="re-provision"):
        client.hello(expected_config_hash=0x1234)
