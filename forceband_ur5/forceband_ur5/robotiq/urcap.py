"""Client of the Robotiq URCap text protocol (TCP port 63352 on the UR controller).

The URCap's server accepts one command per line: `SET <VAR> <n> [<VAR> <n> ...]` answered `ack`, and
`GET <VAR>` answered `<VAR> <n>`. Variables used here: ACT (activate), GTO (go to requested position),
POS (requested position / actual position on GET), SPE, FOR, STA (activation status), OBJ (object status),
PRE (requested position echo), FLT (fault)."""
import socket

URCAP_PORT = 63352
READ_VARIABLES = ("STA", "OBJ", "POS", "PRE", "FLT")
_MAX_REPLY = 1024


class GripperLinkError(RuntimeError):
    """The gripper link failed; the message says what happened and what to check."""


class UrcapClient:
    def __init__(self, host: str, port: int = URCAP_PORT, timeout_s: float = 1.0):
        self.host = host
        self.port = port
        self.timeout_s = timeout_s
        self._socket = None
        self._buffer = b""

    @property
    def connected(self) -> bool:
        return self._socket is not None

    def connect(self) -> None:
        self.close()
        try:
            self._socket = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as error:
            raise GripperLinkError(
                f"cannot reach the Robotiq URCap server at {self.host}:{self.port} ({error}); check that the UR "
                "controller is on, the Robotiq URCap is installed and the gripper is powered") from error
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buffer = b""

    def close(self) -> None:
        if self._socket is not None:
            try:
                self._socket.close()
            finally:
                self._socket = None

    def _transact(self, *lines: str) -> list:
        """Send the lines in one write (the server answers them in order) and read one reply per line."""
        if self._socket is None:
            raise GripperLinkError(f"not connected to {self.host}:{self.port}")
        replies = []
        try:
            self._socket.sendall("".join(f"{line}\n" for line in lines).encode("ascii"))
            for line in lines:
                while b"\n" not in self._buffer:
                    chunk = self._socket.recv(_MAX_REPLY)
                    if not chunk:
                        raise GripperLinkError(f"the URCap server at {self.host}:{self.port} closed the connection")
                    self._buffer += chunk
                    if len(self._buffer) > _MAX_REPLY:
                        raise GripperLinkError(f"reply to {line!r} exceeds {_MAX_REPLY} bytes without a newline: "
                                               "the peer does not speak the URCap protocol")
                reply, self._buffer = self._buffer.split(b"\n", 1)
                try:
                    replies.append(reply.decode("ascii").strip())
                except UnicodeDecodeError as error:
                    raise GripperLinkError(f"non-ASCII reply {reply[:32]!r} to {line!r}: the peer does not speak "
                                           "the URCap protocol") from error
        except socket.timeout as error:
            self.close()
            raise GripperLinkError(f"no reply to {lines[0]!r} within {self.timeout_s} s from {self.host}:{self.port}") \
                from error
        except OSError as error:
            self.close()
            raise GripperLinkError(f"link to {self.host}:{self.port} failed: {error}") from error
        except GripperLinkError:
            self.close()
            raise
        return replies

    def set(self, **variables: int) -> None:
        """One SET line for all variables (they take effect together), e.g. set(POS=128, SPE=255, FOR=0)."""
        line = "SET " + " ".join(f"{name} {int(value)}" for name, value in variables.items())
        reply, = self._transact(line)
        if reply != "ack":
            self.close()
            raise GripperLinkError(f"expected 'ack' to {line!r}, got {reply!r}")

    def _parse(self, variable: str, reply: str) -> int:
        parts = reply.split()
        if len(parts) != 2 or parts[0] != variable or not parts[1].lstrip("-").isdigit():
            self.close()
            raise GripperLinkError(f"expected '{variable} <number>' to 'GET {variable}', got {reply!r}")
        return int(parts[1])

    def get(self, variable: str) -> int:
        reply, = self._transact(f"GET {variable}")
        return self._parse(variable, reply)

    def read_status(self) -> dict:
        """All status variables in one pipelined round trip."""
        replies = self._transact(*(f"GET {name}" for name in READ_VARIABLES))
        return {name: self._parse(name, reply) for name, reply in zip(READ_VARIABLES, replies)}
