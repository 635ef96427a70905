#!/usr/bin/env python3
"""Memory of a running clamp-planner under two resource attacks (docs/service.md, "Connections").

  scripts/resource-attack.py --pid PID --addr 127.0.0.1:50051 [--streams 10000]
      [--stream-connections 1] [--idle 1000]

1. Streams: each of --stream-connections HTTP/2 connections (kept open together) opens
   --streams Health/Check streams with headers only
   (no body, never ended), as fast as the socket takes them; the server must refuse those past
   its SETTINGS_MAX_CONCURRENT_STREAMS with RST_STREAM (REFUSED_STREAM).
2. Idle sockets: --idle TCP connections that send nothing (they never finish the HTTP/2
   handshake); the server must close them after its handshake timeout, and refuse those past
   --max-connections.

Before, during and after each attack it prints the server's VmRSS (from /proc/PID/status)
and whether a fresh Health/Check on a new connection answers. Standard library only: frames
are written by hand (HPACK literals without Huffman or the dynamic table).
"""

import argparse
import socket
import struct
import time

PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"
HEADERS, RST_STREAM, SETTINGS, GOAWAY = 0x1, 0x3, 0x4, 0x7


def frame(kind, flags, stream, payload=b""):
    return struct.pack(">I", len(payload))[1:] + bytes([kind, flags]) + struct.pack(">I", stream) + payload


def literal(index, value):
    head = bytes([index]) if index < 15 else bytes([15, index - 15])
    return head + bytes([len(value)]) + value


def grpc_headers(path):
    block = bytes([0x80 | 3, 0x80 | 6])  # :method POST, :scheme http
    block += literal(4, path) + literal(1, b"localhost") + literal(31, b"application/grpc")
    return block + bytes([0, 2]) + b"te" + bytes([8]) + b"trailers"


def grpc_message(payload=b""):
    return b"\x00" + struct.pack(">I", len(payload)) + payload


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def read_frames(sock, until):
    """Frames (kind, flags, stream, payload) read until `until(frame)` is true or the peer closes."""
    buffer = b""
    while True:
        while len(buffer) >= 9:
            length = int.from_bytes(buffer[:3], "big")
            if len(buffer) < 9 + length:
                break
            kind, flags = buffer[3], buffer[4]
            stream = int.from_bytes(buffer[5:9], "big") & 0x7FFFFFFF
            payload = buffer[9 : 9 + length]
            buffer = buffer[9 + length :]
            if kind == SETTINGS and not flags & 1:
                sock.sendall(frame(SETTINGS, 1, 0))
            if until((kind, flags, stream, payload)):
                return True
        chunk = sock.recv(65536)
        if not chunk:
            return False
        buffer += chunk


def health_answers(addr, timeout=5.0):
    """A fresh connection's Health/Check gets a response HEADERS frame within `timeout`."""
    try:
        with socket.create_connection(addr, timeout=timeout) as sock:
            sock.sendall(PREFACE + frame(SETTINGS, 0, 0))
            sock.sendall(frame(HEADERS, 0x4, 1, grpc_headers(b"/grpc.health.v1.Health/Check")))
            sock.sendall(frame(0x0, 0x1, 1, grpc_message()))
            return read_frames(sock, lambda f: f[0] == HEADERS and f[2] == 1)
    except OSError:
        return False


def report(label, pid, addr):
    print(f"{label:<44} VmRSS {rss_kib(pid) / 1024:8.1f} MiB   health answers: {health_answers(addr)}")


def streams_attack(pid, addr, count, connections):
    report("before the stream attack", pid, addr)
    block = grpc_headers(b"/grpc.health.v1.Health/Check")
    socks, refused = [], 0
    for _ in range(connections):
        sock = socket.create_connection(addr)
        sock.sendall(PREFACE + frame(SETTINGS, 0, 0))
        batch = b""
        for i in range(count):
            batch += frame(HEADERS, 0x4, 2 * i + 1, block)  # END_HEADERS, stream left open
            if len(batch) > 60000:
                sock.sendall(batch)
                batch = b""
        sock.sendall(batch)
        # Count the RST_STREAMs until the server goes quiet: every stream past the limit gets one.
        sock.settimeout(0.5)
        seen = {"rst": 0}

        def count_resets(f, seen=seen):
            if f[0] == RST_STREAM:
                seen["rst"] += 1
            return False

        try:
            read_frames(sock, count_resets)
        except socket.timeout:
            pass
        refused += seen["rst"]
        socks.append(sock)
    report(f"{connections} x {count} streams sent, {refused} refused", pid, addr)
    for sock in socks:
        sock.close()
    report("after the stream attack's connections closed", pid, addr)


def idle_attack(pid, addr, count):
    report("before the idle-socket attack", pid, addr)
    sockets = []
    for _ in range(count):
        try:
            sockets.append(socket.create_connection(addr, timeout=5.0))
        except OSError as error:
            print(f"  connect failed after {len(sockets)}: {error}")
            break
    start = time.monotonic()
    report(f"{len(sockets)} idle sockets open", pid, addr)
    # Wait (observably) until the server has closed every one of them.
    open_ones = list(sockets)
    while open_ones and time.monotonic() - start < 120:
        still = []
        for sock in open_ones:
            sock.settimeout(0.01)
            try:
                if sock.recv(1) == b"":
                    sock.close()
                    continue
            except socket.timeout:
                pass
            except OSError:
                sock.close()
                continue
            still.append(sock)
        open_ones = still
    print(f"  the server closed {len(sockets) - len(open_ones)} of {len(sockets)} in {time.monotonic() - start:.1f} s")
    report("after the idle sockets were closed", pid, addr)
    for sock in open_ones:
        sock.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pid", type=int, required=True)
    parser.add_argument("--addr", default="127.0.0.1:50051")
    parser.add_argument("--streams", type=int, default=10000)
    parser.add_argument("--stream-connections", type=int, default=1)
    parser.add_argument("--idle", type=int, default=1000)
    args = parser.parse_args()
    host, port = args.addr.rsplit(":", 1)
    addr = (host, int(port))
    streams_attack(args.pid, addr, args.streams, args.stream_connections)
    idle_attack(args.pid, addr, args.idle)


if __name__ == "__main__":
    main()
