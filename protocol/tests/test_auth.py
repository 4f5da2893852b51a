"""Signed control in Python: accepted once; replay, flipped bit, unsigned and other-session
messages refused and counted; no signed sequence locks the host out; key files; and the
signed-command client against a small robot stand-in."""

import contextlib
import json
import socket
import threading
from pathlib import Path

import pytest
from cobs import cobs
from hypothesis import given
from hypothesis import strategies as st

from critter_protocol import errors
from critter_protocol.auth import (
    COUNTER_MAX,
    Key,
    SessionKey,
    Signer,
    Verifier,
    nack_reason,
    sign,
    unsigned_command,
)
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
    Request,
    SignedCommand,
    SignedControlDrop,
    Status,
    Version,
)

KEY_HEX = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f"
KEY = Key.parse(KEY_HEX)
HOST_NONCE = bytes([0x11]) * 16
BOOT_NONCE = bytes([0x5E]) * 16


def session():
    """A verifier with a session open for HOST_NONCE, and that session's key."""
    verifier = Verifier(KEY, BOOT_NONCE)
    robot_nonce = verifier.open_session(HOST_NONCE)
    return verifier, SessionKey(KEY, HOST_NONCE, robot_nonce)


def test_accepted_once_then_replay_refused():
    verifier = Verifier(KEY, BOOT_NONCE)
    robot_nonce = verifier.open_session(HOST_NONCE)
    signer = Signer(KEY, HOST_NONCE, robot_nonce)
    key = SessionKey(KEY, HOST_NONCE, robot_nonce)
    drop = signer.sign(ControlDrop.Wheels(commands=(21, -21, 0)))
    verifier.verify(drop)
    with pytest.raises(errors.ReplayedError):
        verifier.verify(drop)
    with pytest.raises(errors.ReplayedError):
        verifier.verify(sign(key, 0, ControlDrop.Action(action=1)))
    verifier.verify(signer.sign(ControlDrop.Action(action=2)))
    assert verifier.last_counter == 2
    assert (verifier.refusals.unsigned, verifier.refusals.bad_tag, verifier.refusals.replayed) == (
        0,
        0,
        2,
    )


def test_unsigned_and_wrong_key_refused():
    verifier, _ = session()
    with pytest.raises(errors.UnsignedError):
        verifier.verify(SignedControlDrop(counter=1, body=ControlDrop.Action(action=0), tag=None))
    with pytest.raises(errors.BadTagError):
        verifier.verify(
            sign(SessionKey(Key(bytes(32)), HOST_NONCE, bytes(16)), 2, ControlDrop.Action(action=0))
        )
    assert verifier.last_counter is None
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
    verifier, key = session()
    wire = encode_frame(Frame(seq=3, message=sign(key, 77, Request(id=501, command=body))))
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
            fresh = Verifier(KEY, BOOT_NONCE)
            fresh.open_session(HOST_NONCE)
            try:
                fresh.verify(message)
                accepted += 1
            except errors.AuthError:
                refused += 1
    assert accepted == 0
    assert refused > 100
    verifier.verify(decode_frame(wire).message)


def test_a_message_of_another_session_is_refused():
    verifier = Verifier(KEY, BOOT_NONCE)
    stray = sign(SessionKey(KEY, HOST_NONCE, bytes(16)), 1, ControlDrop.Action(action=0))
    with pytest.raises(errors.NoSessionError):
        verifier.verify(stray)
    first = verifier.open_session(HOST_NONCE)
    recorded = sign(
        SessionKey(KEY, HOST_NONCE, first),
        1,
        Request(id=1, command=Command.SetMode(mode=Mode.Learn())),
    )
    verifier.verify_command(recorded)
    # A replayed Hello (the same host nonce) still gets a fresh robot nonce.
    second = verifier.open_session(HOST_NONCE)
    assert second != first and verifier.last_counter is None
    with pytest.raises(errors.BadTagError):
        verifier.verify_command(recorded)
    rebooted = Verifier(KEY, bytes([0x5F]) * 16)
    assert rebooted.open_session(HOST_NONCE) != first
    with pytest.raises(errors.BadTagError):
        rebooted.verify_command(recorded)


def test_the_python_verifier_derives_the_rust_robot_nonces():
    # protocol/vectors/signing.json holds the robot nonce the Rust Verifier gives the first
    # session after a boot with `boot_nonce`.
    vectors = json.loads((Path(__file__).parents[1] / "vectors" / "signing.json").read_text())
    verifier = Verifier(KEY, bytes.fromhex(vectors["boot_nonce"]))
    robot_nonce = verifier.open_session(bytes.fromhex(vectors["host_nonce"]))
    assert robot_nonce.hex() == vectors["robot_nonce"]
    assert verifier.open_session(bytes.fromhex(vectors["host_nonce"])) != robot_nonce


def test_a_signer_at_the_last_counter_says_to_start_a_new_session():
    verifier, _ = session()
    robot_nonce = verifier.open_session(HOST_NONCE)
    signer = Signer(KEY, HOST_NONCE, robot_nonce)
    signer.counter = COUNTER_MAX - 1
    last = signer.sign(ControlDrop.Action(action=1))
    assert last.counter == COUNTER_MAX
    verifier.verify(last)
    with pytest.raises(errors.SessionExhaustedError, match="send Hello"):
        signer.sign(ControlDrop.Action(action=1))
    assert signer.counter == COUNTER_MAX


_STEP = st.one_of(
    st.integers(min_value=0, max_value=COUNTER_MAX),
    st.sampled_from([0, 1, COUNTER_MAX - 1, COUNTER_MAX]),
    st.just("hello"),
)


@given(history=st.lists(_STEP, max_size=30))
def test_no_sequence_of_signed_messages_locks_the_host_out(history):
    """Whatever validly signed messages (any counters, including 2^64-1) and Hellos came before,
    the host gets a message accepted: the next counter of its session, else a new session."""
    verifier = Verifier(KEY, BOOT_NONCE)
    key = None
    for i, step in enumerate(history):
        if step == "hello":
            host_nonce = i.to_bytes(16, "little")
            key = SessionKey(KEY, host_nonce, verifier.open_session(host_nonce))
        elif key is not None:
            with contextlib.suppress(errors.ReplayedError):
                verifier.verify(sign(key, step, ControlDrop.Action(action=0)))
    last = verifier.last_counter
    if key is not None and (last is None or last < COUNTER_MAX):
        verifier.verify(sign(key, 1 if last is None else last + 1, ControlDrop.Action(action=0)))
    else:
        host_nonce = bytes([0xEE]) * 16
        signer = Signer(KEY, host_nonce, verifier.open_session(host_nonce))
        verifier.verify(signer.sign(ControlDrop.Action(action=0)))


def test_key_files(tmp_path):
    assert Key.parse(f"# robot 1\n\n{KEY_HEX}\n") == KEY
    assert repr(KEY) == "Key(..)"
    for text, fragment in [
        ("# nothing\n", "holds no key"),
        ("abcd", "4 hex digits"),
        (KEY_HEX[:62] + "zz", "position 62"),
        (f"{KEY_HEX}\n{KEY_HEX}", "more than one"),
        # Lines end at "\n" only and only white space is trimmed, as in Rust's Key::parse: a
        # vertical tab leaves the key inside the comment, a file separator is not white space.
        (f"# comment\x0b{KEY_HEX}", "holds no key"),
        (f"\x1c{KEY_HEX}", "position 0"),
        (f"{KEY_HEX}\r{KEY_HEX}", "position 64"),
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
        self.verifier = Verifier(KEY, BOOT_NONCE)
        self.config_hash = config_hash
        self.mode = ModeKind.Idle
        self.seq = 0
        self.applied: list[int] = []
        self.lose_first_answer: set[int] = set()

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
                    verdict = hello_verdict(m, self.config_hash)
                    if verdict == HelloVerdict.Accepted:
                        robot_nonce = self.verifier.open_session(m.host_nonce)
                    else:
                        self.verifier.end_session()
                        robot_nonce = bytes(16)
                    self.reply(
                        HelloAck(
                            PROTOCOL_VERSION,
                            Version(0, 1, 0),
                            self.config_hash,
                            verdict,
                            robot_nonce,
                        )
                    )
                elif isinstance(m, SignedCommand):
                    request = m.body
                    try:
                        self.verifier.verify_command(m)
                    except errors.AuthError as e:
                        self.reply(Nack(frame.seq, request.id, nack_reason(e), None))
                        continue
                    if isinstance(request.command, Command.GetStatus):
                        self.reply(Status(self.mode, 0, 0, 0, 0, 2, 500, *([0] * 13), 500))
                    elif isinstance(request.command, Command.SetMode):
                        # As the firmware: a retry of a decided request gets the same answer.
                        if self.verifier.recall(request.id) is None:
                            self.applied.append(request.id)
                            self.mode = ModeKind.Learning
                            self.verifier.remember(request.id, True)
                        if request.id in self.lose_first_answer:
                            self.lose_first_answer.discard(request.id)
                            continue
                        self.reply(Ack(frame.seq, request.id))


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


def test_client_signs_state_changes_in_a_session(linked):
    client, robot = linked
    with pytest.raises(errors.HandshakeError, match="call hello"):
        client.command(Command.SetMode(mode=Mode.Learn()))
    ack = client.hello(expected_config_hash=0xC0FFEE)
    assert ack.verdict == HelloVerdict.Accepted and client.signer.counter == 0
    assert isinstance(client.command(Command.SetMode(mode=Mode.Learn())), Ack)
    assert client.signer.counter == 1
    status = client.command(Command.GetStatus())
    assert isinstance(status, Status) and status.mode == ModeKind.Learning
    # A replay of an old counter is refused by the robot with a Nack, raised as NackError.
    client.signer.counter = 0
    with pytest.raises(errors.NackError, match="Replayed"):
        client.command(Command.SetMode(mode=Mode.Stop()))
    assert robot.verifier.refusals.replayed == 1


def test_a_retried_command_is_resigned_and_applied_once(linked):
    client, robot = linked
    client.hello(expected_config_hash=0xC0FFEE)
    client.timeout = 0.3
    # The robot applies request 1 but its Ack is lost: without retries the client gives up.
    robot.lose_first_answer.add(1)
    with pytest.raises(errors.LinkTimeoutError):
        client.command(Command.SetMode(mode=Mode.Learn()))
    assert robot.applied == [1]
    # With retries: request 2's first Ack is lost, the retry carries the same id under a fresh
    # counter (no Replayed), and the robot answers it without applying it again.
    robot.lose_first_answer.add(2)
    counter = client.signer.counter
    ack = client.command(Command.SetMode(mode=Mode.Learn()), retries=2)
    assert isinstance(ack, Ack) and ack.request_id == 2
    assert robot.applied == [1, 2]
    assert client.signer.counter == counter + 2
    assert robot.verifier.refusals.replayed == 0
    with pytest.raises(errors.EncodeError, match="retries"):
        client.command(Command.GetStatus(), retries=-1)


def test_the_client_opens_a_new_session_when_its_counter_is_spent(linked):
    client, robot = linked
    client.hello(expected_config_hash=0xC0FFEE)
    client.signer.counter = COUNTER_MAX - 1
    assert isinstance(client.command(Command.SetMode(mode=Mode.Learn())), Ack)
    first = client.hello_ack.robot_nonce
    # The next signed command needs a counter above 2^64-1: the client says Hello again first.
    assert isinstance(client.command(Command.SetMode(mode=Mode.Learn())), Ack)
    assert client.hello_ack.robot_nonce != first and client.signer.counter == 1
    assert robot.verifier.refusals.replayed == 0


def test_client_refuses_a_configuration_mismatch(linked):
    client, _ = linked
    with pytest.raises(errors.HandshakeError, match="re-provision"):
        client.hello(expected_config_hash=0x1234)
