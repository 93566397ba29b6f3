import math, socket, struct, time

PACKET = struct.Struct("<4sBBHIddd")          # device -> station, 36 bytes
REPLY = struct.Struct("<4sBBBxHxxIIxxxx24d")  # station -> device, version 2, 216 bytes
REACH, DWELL = 2, 3


def play(port=9870, seconds=30.0, slot=0, k=60.0, b=14.0, on_send=None, silent=None,
         until=None):
    """Play trials for ``seconds`` or until ``until()`` is true; ``on_send(fx, fy)`` sees
    every force sent; no packet goes out while ``silent(t, state)`` is true (t: s since
    the start, state: the newest reply or None)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    station, seq, fx, fy, state = ("127.0.0.1", port), 0, 0.0, 0.0, None
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds and not (until and until()):
        if not (silent and silent(t, state)):
            sock.sendto(PACKET.pack(b"STN1", 2, 1, slot, seq, time.monotonic(), fx, fy), station)
            seq = (seq + 1) % 2**32
            if on_send:
                on_send(fx, fy)
        time.sleep(0.001)
        try:
            while True:  # keep the newest reply
                state = REPLY.unpack(sock.recv(256))
        except BlockingIOError:
            pass
        if state is None:
            continue
        phase, (x, y, vx, vy) = state[2], state[9:13]
        tx, ty, (ax, ay, bx, by), (sx, sy) = state[17], state[18], state[20:24], state[24:26]
        if phase in (REACH, DWELL):
            gx, gy = tx, ty
            if not math.isnan(ax):  # the obstacle a-b is live: pass it beyond its end b
                ux, uy = tx - sx, ty - sy
                u, n = math.hypot(ux, uy), math.hypot(bx - ax, by - ay)
                mx, my = (ax + bx) / 2, (ay + by) / 2
                if (x - mx) * ux + (y - my) * uy < 0:  # not past the obstacle's line yet
                    # aim 2 cm beyond b and 2 cm past the line, so the point crosses it
                    gx = bx + 0.02 * (bx - ax) / n + 0.02 * ux / u
                    gy = by + 0.02 * (by - ay) / n + 0.02 * uy / u
        else:
            gx, gy = (sx, sy) if not math.isnan(sx) else (x, y)
        fx, fy = k * (gx - x) - b * vx, k * (gy - y) - b * vy
    sock.close()


if __name__ == "__main__":  # python examples/udp_minimal_client.py [PORT [SECONDS]]
    import sys
    play(*(f(a) for f, a in zip((int, float), sys.argv[1:])))
