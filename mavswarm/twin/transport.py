"""Byte transports for vehicle links (asyncio): UDP in/out, TCP client/server, serial; URLs.

URLs, pymavlink or MAVSDK style (`udpin:H:P` and `udpin://H:P` are the same):
- `udpin:HOST:PORT` (alias `udp:`): bind HOST:PORT. A dedicated link talks to the first
  address whose datagram carries a valid frame (PX4's API link sends to 14540+i first); a
  shared one (the URL listed for several vehicles) answers each vehicle at the address its own
  frames come from. `?peer=PHOST:PPORT` accepts only that sender; datagrams from any other
  address are counted and dropped (a stray program must not take a link over).
- `udpout:HOST:PORT`: send to HOST:PORT from an OS-chosen local port; accept only from there.
- `tcp:HOST:PORT` / `tcpout:`: a TCP client. A refused (not yet listening) or closed
  connection is retried with backoff (`TCP_RETRY_S`) until the link is closed: an autopilot
  still starting, or one that restarts, is reached when it listens (each (re)connection resets
  the stream parser and is reported to `on_link`). `tcpin:HOST:PORT`: listen, serve one client
  at a time (the next one once it has gone).
- serial: `/dev/ttyUSB0,57600`, `serial:/dev/ttyUSB0:57600` or `serial:///dev/ttyUSB0:57600`
  (raw termios, no pyserial).
Hosts are IPv4 addresses or `localhost` (no name lookups at run time); anything else is
rejected when the mission loads, naming the URL.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import ipaddress
import os
import socket
import termios
import tty
from collections.abc import Callable
from dataclasses import dataclass

# 0 keeps the OS default (about 200 kB). Deliberately small: when a fast fleet outruns the
# server, the kernel drops the oldest telemetry instead of queueing seconds of stale positions
# (a big buffer turns overload into latency, and latency into ever longer rounds).
RCVBUF_BYTES = 0
Address = tuple[str, int]
OnData = Callable[[bytes, "Address | None"], int]  # returns how many valid frames it carried
OnDrop = Callable[[str], None]
OnLink = Callable[[str, str], None]  # (event "connected" | "closed", what happened, readable)
TCP_RETRY_S = (0.25, 2.0)  # first and longest wait between TCP connection attempts
TCP_CONNECT_TIMEOUT_S = 5.0
TCP_TX_BUFFER_MAX = 1 << 20  # bytes queued for a peer that does not read: then frames drop
_TCP_RETRYABLE = {errno.ECONNREFUSED, errno.ECONNRESET, errno.ECONNABORTED, errno.ETIMEDOUT,
                  errno.EHOSTUNREACH, errno.ENETUNREACH}
_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp",
            "tcpout": "tcp", "tcpin": "tcpin", "serial": "serial"}


class LinkOpenError(RuntimeError):
    """A link that cannot be opened (port in use, no such device): names the URL."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URL."""

    kind: str  # udpin | udpout | tcp | tcpin | serial
    host: str = ""
    port: int = 0
    peer: tuple[str, int] | None = None
    device: str = ""
    baud: int = 57600

    @property
    def datagram(self) -> bool:
        """True for UDP links (each datagram parsed on its own)."""
        return self.kind in ("udpin", "udpout")


def _host_port(text: str, url: str, need_host: bool) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"bad link URL {url!r}: expected HOST:PORT")
    if host == "localhost":
        host = "127.0.0.1"
    if not host:
        if need_host:
            raise ValueError(f"bad link URL {url!r}: needs a host to send to")
        host = "0.0.0.0"
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise ValueError(f"bad link URL {url!r}: host {host!r} is not an IPv4 address or "
                         "localhost") from None
    if need_host and int(port) == 0:
        raise ValueError(f"bad link URL {url!r}: port 0 cannot be sent to")
    return host, int(port)


def parse_url(url: str) -> Endpoint:
    """Parse a pymavlink- or MAVSDK-style link URL; raises ValueError naming the URL."""
    u = url.strip()
    if u.startswith("/") or u.upper().startswith("COM"):
        dev, _, baud = u.partition(",")
        return _serial(dev, baud, url)
    scheme, sep, rest = u.partition(":")
    kind = _SCHEMES.get(scheme.lower()) if sep else None
    if kind is None:
        raise ValueError(f"bad link URL {url!r}: use udpin:, udpout:, tcp:, tcpin:, serial: "
                         "(or their MAVSDK forms udpin://, udpout://, tcpout://, serial://) or "
                         "a serial device")
    if rest.startswith("//"):  # MAVSDK form
        rest = rest[2:]
    if kind == "serial":
        dev, _, baud = rest.rpartition(":")
        return _serial(dev or rest, baud if dev else "", url)
    rest, _, query = rest.partition("?")
    host, port = _host_port(rest, url, need_host=kind in ("udpout", "tcp"))
    peer = None
    if query:
        key, _, value = query.partition("=")
        if key != "peer" or kind != "udpin":
            raise ValueError(f"bad link URL {url!r}: unknown option {key!r}")
        peer = _host_port(value, url, need_host=True)
    return Endpoint(kind, host, port, peer=peer)


def _serial(dev: str, baud: str, url: str) -> Endpoint:
    if not (dev.startswith("/") or dev.upper().startswith("COM")) or len(dev) < 2:
        raise ValueError(f"bad link URL {url!r}: a serial device is a path such as /dev/ttyUSB0")
    if baud and not baud.isdigit():
        raise ValueError(f"bad link URL {url!r}: baud rate must be a number")
    return Endpoint("serial", device=dev, baud=int(baud) if baud else 57600)


def open_error(url: str, ep: Endpoint, exc: OSError) -> LinkOpenError:
    """A LinkOpenError naming the URL and, for a busy port, the port."""
    if exc.errno == errno.EADDRINUSE:
        why = f"port {ep.port} is already in use"
    elif exc.errno == errno.EADDRNOTAVAIL:
        why = f"address {ep.host} is not on this machine"
    elif exc.errno == errno.ECONNREFUSED:
        why = f"connection to {ep.host}:{ep.port} refused"
    else:
        why = exc.strerror or str(exc)
    return LinkOpenError(f"cannot open the vehicle link {url}: {why}")


# datagrams read per readiness callback: one event-loop pass each otherwise, but all open UDP
# links share one budget per pass, so a thousand links cannot starve timers and signals
_RX_BUDGET = 1024
_open_udp_links = [0]


class Transport:
    """One open link: feeds received bytes (and, for UDP, the sender) to `on_data`;
    `send(bytes[, addr])` writes them out. `multi`: a UDP port serving many senders (no peer
    lock; the caller answers each at its own address). `sock`: an already bound UDP socket.
    `on_link(event, text)`: a TCP stream (re)connected or closed (the caller resets its parser
    and may log `text`); `last_error` says why the TCP client is not connected."""

    def __init__(self, endpoint: Endpoint, on_data: OnData, on_drop: OnDrop | None = None,
                 multi: bool = False, sock: socket.socket | None = None,
                 on_link: OnLink | None = None) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.on_drop = on_drop or (lambda _kind: None)
        self.multi = multi
        self._sock = sock
        self._server: asyncio.AbstractServer | None = None
        self.peer: tuple[str, int] | None = None
        self.local_addr: tuple[str, int] | None = None
        self._udp: socket.socket | None = None  # non-blocking, read in bursts
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task | None = None
        self._fd: int | None = None
        self.on_link = on_link or (lambda _event, _text: None)
        self.connects = 0  # TCP connections made (client) or accepted (server)
        self.last_error = ""
        self._closed = False

    async def open(self) -> None:
        """Bind or connect."""
        ep = self.endpoint
        loop = asyncio.get_running_loop()
        if ep.kind == "udpin":
            self.peer = ep.peer
            self._open_udp(loop, (ep.host, ep.port))
        elif ep.kind == "udpout":
            self.peer = (_resolve(ep.host), ep.port)
            self._open_udp(loop, ("127.0.0.1" if self.peer[0] == "127.0.0.1" else "0.0.0.0", 0))
        elif ep.kind == "tcp":
            reader = await self._tcp_connect()  # at once if it listens; else in the background
            self._reader_task = asyncio.create_task(self._tcp_client(reader))
        elif ep.kind == "tcpin":
            self._server = await asyncio.start_server(self._accept, ep.host, ep.port)
        else:
            self._open_serial(loop)

    def _open_udp(self, loop: asyncio.AbstractEventLoop, local: Address) -> None:
        sock = self._sock
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind(local)
            except OSError:
                sock.close()
                raise
        sock.setblocking(False)
        if RCVBUF_BYTES:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self._udp = sock
        self.local_addr = sock.getsockname()[:2]
        loop.add_reader(sock.fileno(), self._read_udp)
        _open_udp_links[0] += 1

    def _read_udp(self) -> None:
        sock = self._udp
        for _ in range(max(4, _RX_BUDGET // max(1, _open_udp_links[0]))):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on a connected path
                self.on_drop("socket_error")
                return
            self._datagram(data, addr[:2])

    def _open_serial(self, loop: asyncio.AbstractEventLoop) -> None:
        fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        with contextlib.suppress(termios.error):
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.endpoint.baud}", termios.B57600)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        self._fd = fd
        loop.add_reader(fd, self._read_serial)

    def _read_serial(self) -> None:
        try:
            data = os.read(self._fd, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.on_drop("serial_error")
            return
        if data:
            self.on_data(data, None)

    async def _tcp_connect(self) -> asyncio.StreamReader | None:
        """One connection attempt: the reader, or None (why in `last_error`); an error that
        retrying cannot cure (no such address here) raises OSError."""
        ep = self.endpoint
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection(ep.host, ep.port),
                                                    TCP_CONNECT_TIMEOUT_S)
        except TimeoutError:
            self.last_error = f"connecting to {ep.host}:{ep.port} timed out"
            return None
        except OSError as exc:
            if exc.errno not in _TCP_RETRYABLE:
                raise
            self.last_error = (f"connection to {ep.host}:{ep.port} refused"
                               if exc.errno == errno.ECONNREFUSED else exc.strerror or str(exc))
            return None
        self._writer = writer
        self.last_error = ""
        self.connects += 1
        return reader

    async def _tcp_client(self, reader: asyncio.StreamReader | None) -> None:
        """Read the connection; when it is refused or closes, reconnect with backoff."""
        ep = self.endpoint
        tries = 0
        while not self._closed:
            if reader is None:
                await asyncio.sleep(min(TCP_RETRY_S[1], TCP_RETRY_S[0] * 2 ** min(tries, 8)))
                tries += 1
                try:
                    reader = await self._tcp_connect()
                except OSError as exc:
                    self.last_error = exc.strerror or str(exc)
                if reader is None:
                    continue
            if self.connects > 1 or tries:
                self.on_link("connected", f"link connected ({ep.host}:{ep.port}"
                             + (f", after {tries} attempt(s))" if tries else ")"))
            else:
                self.on_link("connected", "")
            tries = 0
            why = await self._read_stream(reader)
            reader = None
            if self._closed:
                return
            self._writer.close()
            self.last_error = f"{ep.host}:{ep.port} {why}"
            self.on_link("closed", f"link closed: {why}; reconnecting")

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._writer is not None and not self._writer.is_closing():
            self.on_drop("tcp_extra_client")  # one vehicle link, one client
            writer.close()
            return
        self._writer = writer
        self.connects += 1
        self.on_link("connected", "" if self.connects == 1 else "link: a client connected")
        why = await self._read_stream(reader)
        if self._writer is writer and not self._closed:
            writer.close()  # gone: the next client may connect
            self.on_link("closed", f"link closed: {why}")

    async def _read_stream(self, reader: asyncio.StreamReader) -> str:
        """Feed the stream to `on_data` until it ends; says how it ended."""
        try:
            while data := await reader.read(65536):
                self.on_data(data, None)
        except ConnectionError as exc:
            return f"connection {type(exc).__name__}"
        return "closed by the peer"

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.peer is not None and addr != self.peer:
            self.on_drop("foreign_address")
            return
        accepted = self.on_data(data, addr)
        if self.peer is None and accepted and not self.multi:
            self.peer = addr

    def send(self, data: bytes, addr: Address | None = None) -> bool:
        """Write `data` (to `addr` on a multi-sender UDP port); False (counted as a drop) when
        there is nobody to send to yet."""
        if self._udp is not None:
            dest = addr if addr is not None else self.peer
            if dest is None or self._udp.fileno() < 0:
                self.on_drop("tx_no_peer")
                return False
            try:
                self._udp.sendto(data, dest)
            except (BlockingIOError, InterruptedError):
                self.on_drop("tx_buffer_full")
                return False
            except OSError:
                self.on_drop("socket_error")
                return False
            return True
        if self._writer is not None and not self._writer.is_closing():
            if self._writer.transport.get_write_buffer_size() > TCP_TX_BUFFER_MAX:
                self.on_drop("tx_buffer_full")  # the peer stopped reading
                return False
            self._writer.write(data)
            return True
        if self.endpoint.kind in ("tcp", "tcpin"):
            self.on_drop("tx_not_connected")
            return False
        if self._fd is not None:
            try:
                os.write(self._fd, data)
                return True
            except OSError:
                self.on_drop("serial_error")
        return False

    def close(self) -> None:
        """Close the socket / stream / device (idempotent)."""
        self._closed = True
        if self._udp is not None and self._udp.fileno() >= 0:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._udp.fileno())
            self._udp.close()
            _open_udp_links[0] -= 1
        if self._writer is not None:
            self._writer.close()
        if self._server is not None:
            self._server.close()
        if self._reader_task is not None:
            self._reader_task.cancel()
        if self._fd is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None


def _resolve(host: str) -> str:
    return "127.0.0.1" if host in ("localhost", "") else host
