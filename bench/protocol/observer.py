"""A bus observer's view of E2E validity: which frames a receiver would have taken.

The recorder, the judge and the fault matrix see every frame but take part in no session. They
follow the sessions from the SessionGrant frames on the bus (each granted session resets that
driver node's streams) and check each protected frame the way its receiver does: stateless for
plain streams, with an :class:`~bench.protocol.e2e.E2EReceiver` for the streams whose CRC binds the
frame count (TorqueSetpoint). Pure: frames in, booleans out.
"""

from __future__ import annotations

from bench.errors import ProtocolError
from bench.protocol.codec import Codec
from bench.protocol.e2e import E2EReceiver, Verdict

__all__ = ["SessionObserver"]


class SessionObserver:
    """Feed it every frame in bus order with :meth:`valid`; it says whether the frame is genuine.

    ``max_delta``: the receivers' alive-counter tolerance (the driver's ``e2e_max_delta``).
    """

    def __init__(self, codec: Codec, *, max_delta: int = 2) -> None:
        self.codec = codec
        self.max_delta = max_delta
        self.sessions: dict[int, int] = {}  # driver node id -> granted session
        self._rx: dict[tuple[str, int], E2EReceiver] = {}
        self._grant_class = codec.spec("SessionGrant").message_class
        self._ctl_class = codec.spec("DriverControl").message_class

    def valid(self, name: str, node_id: int, data: bytes) -> bool:
        """True if ``data`` (a frame of message ``name`` for ``node_id``) passes its E2E check.

        Unprotected messages are always valid. For TorqueSetpoint "valid" means what the driver's
        receiver says: the next frame of the session's stream (OK), not a repeat or a replay.
        """
        codec = self.codec
        spec = codec.messages[name]
        if not spec.protected:
            return True
        if len(data) != spec.length:
            return False
        if spec.message_class == self._grant_class:
            if not codec.check_e2e(name, data, node_id, 0):
                return False
            session = data[2] | (data[3] << 8)
            if session & 0xFF and self.sessions.get(node_id) != session:
                self.sessions[node_id] = session
                for (n, node), rx in self._rx.items():
                    if node == node_id:
                        rx.reset(session)
            return True
        session = self.sessions.get(node_id, 0) if spec.e2e_session else 0
        if spec.e2e_extended:
            key = (name, node_id)
            rx = self._rx.get(key)
            if rx is None:
                rx = self._rx[key] = codec.e2e_receiver(name, node_id=node_id, session=session,
                                                        max_delta=self.max_delta)
            return rx.check(data, 0.0) is Verdict.OK
        if codec.check_e2e(name, data, node_id, session):
            return True
        if spec.message_class == self._ctl_class:  # OPEN_SESSION, or a stop sent outside any session
            return codec.check_e2e(name, data, node_id, 0)
        return False

    def freshness_of(self, name: str, node_id: int) -> int | None:
        """Frame count of the last valid frame of an extended stream (None: none yet)."""
        rx = self._rx.get((name, node_id))
        return None if rx is None else rx.last_freshness

    def valid_frame(self, arbitration_id: int, data: bytes) -> bool:
        """:meth:`valid` for a raw frame (False for an id the DBC does not know)."""
        try:
            name, node_id = self.codec.identify(arbitration_id)
        except ProtocolError:
            return False
        return self.valid(name, node_id, data)
