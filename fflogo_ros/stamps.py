"""Header stamp checks of the input clouds: invalid, far future, out of order, or a jump of the clock backwards."""
from __future__ import annotations

from builtin_interfaces.msg import Time

from .pointcloud import BAD_STAMP, FUTURE_STAMP, OUT_OF_ORDER, MalformedCloud

OK, CLOCK_RESET = "ok", "clock_reset"


def check_stamp(stamp: Time, now: float | None, last: float | None, max_future: float, reset_after: float) -> str:
    """OK, or CLOCK_RESET when stamp lies more than reset_after s before the last handled frame (a restarted bag or
    driver: the track restarts); MalformedCloud for a zero, negative or non-normalised stamp (nanosec >= 1e9), one
    more than max_future s ahead of now (None: the clock is unknown; max_future 0: no check), or one not newer than
    the last frame by less than reset_after (a duplicate or reordered frame)."""
    if stamp.nanosec >= 1_000_000_000 or stamp.sec < 0 or (stamp.sec == 0 and stamp.nanosec == 0):
        raise MalformedCloud(BAD_STAMP, f"header stamp sec={stamp.sec} nanosec={stamp.nanosec} is not a valid time")
    t = stamp.sec + stamp.nanosec * 1e-9
    if max_future > 0 and now is not None and now > 0 and t > now + max_future:
        raise MalformedCloud(FUTURE_STAMP, f"header stamp {t:.3f} is {t - now:.1f} s ahead of the clock "
                                           f"(stamps.max_future {max_future:g} s)")
    if last is not None and t <= last:
        if last - t > reset_after:
            return CLOCK_RESET
        raise MalformedCloud(OUT_OF_ORDER, f"header stamp {t:.3f} is not newer than the last frame's {last:.3f}")
    return OK
