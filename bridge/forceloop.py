"""The 1 kHz force loop, separate from the network.

Every iteration (paced by `time.sleep` against absolute deadlines, never a spin-wait):
1. the freshest handle state gives the operator's command u_op (rate-control mapping);
2. the latest server tick gives v_opt (smoothed against setpoint steps, tau about 20 ms);
3. F = Kp (v_opt - u_op) (plus a weak centring spring), saturated by scaling the vector;
4. F is multiplied by the safety gains: zero unless the server says a haptic condition is
   running, ramped in over 0.1 s after enabling, ramped by the watchdog to reach zero when no
   tick came for 200 ms (over its last 25 ms), and cut at once on a transport error;
5. the device renders F and returns the next handle state.

The network side (`bridge.client`) only touches the `SetpointBox` and reads `LoopOutput`.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from bridge.devices.base import GRIP_BIT, ZERO_STATE, Device, DeviceError, HandleState
from bridge.mapping import MappingParams, axes_to_command, centring_force, guidance_force, saturate
from bridge.protocol import DEFAULT_CONFIG, ServerConfig, ServerTick

LOOP_HZ = 1000.0
WATCHDOG_S = 0.200
"""No tick for this long: the force is zero (ramped down over the WATCHDOG_RAMP_S before, so
that jitter of the last tick still leaves the force at zero well within 250 ms)."""
WATCHDOG_RAMP_S = 0.025
"""Duration of the watchdog's ramp to zero."""
ENABLE_RAMP_S = 0.100
"""Force fades in over this time when haptics switch on (or after a reconnect)."""
SMOOTH_TAU_S = 0.020
"""Time constant of the first-order filter on v_opt (one server tick is 16.7 ms)."""
GRIP_DEBOUNCE_S = 0.030
REOPEN_EVERY_S = 1.0
LOOP_PRIORITY = 10
"""SCHED_FIFO priority of the force loop thread (the network thread gets a lower one)."""
NETWORK_PRIORITY = 5


def try_realtime_priority(priority: int = 10) -> bool:
    """Put the calling thread in SCHED_FIFO (Linux; children forked later get the normal
    policy back); False where not permitted (needs CAP_SYS_NICE or an rtprio limit)."""
    try:
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (AttributeError, OSError):
        return False
    return True


class SetpointBox:
    """The latest server messages, shared between the network thread and the force loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tick: ServerTick | None = None
        self._tick_mono = 0.0
        self._config: ServerConfig = DEFAULT_CONFIG
        self._config_received = False
        self._connected = False
        self._epoch = 0
        self.lost_mono: float | None = None
        """When the transport was last reported lost (monotonic s)."""

    def set_tick(self, tick: ServerTick, recv_mono: float | None = None) -> None:
        """Store a tick (received at `recv_mono`, monotonic seconds)."""
        with self._lock:
            self._tick = tick
            self._tick_mono = time.monotonic() if recv_mono is None else recv_mono
            self._connected = True

    def set_config(self, config: ServerConfig) -> None:
        with self._lock:
            self._config = config
            self._config_received = True

    def transport_lost(self) -> None:
        """The connection failed or closed: force is cut at the next loop iteration."""
        with self._lock:
            self._connected = False
            self._tick = None
            self._epoch += 1
            self.lost_mono = time.monotonic()

    def snapshot(self) -> tuple[ServerTick | None, float, ServerConfig, bool, bool, int]:
        """(tick, tick_mono, config, config_received, connected, epoch)."""
        with self._lock:
            return (
                self._tick,
                self._tick_mono,
                self._config,
                self._config_received,
                self._connected,
                self._epoch,
            )


def watchdog_gain(age_s: float) -> float:
    """1 until WATCHDOG_S - WATCHDOG_RAMP_S without a tick, then linear to 0 at WATCHDOG_S."""
    start = WATCHDOG_S - WATCHDOG_RAMP_S
    if age_s <= start:
        return 1.0
    if age_s >= WATCHDOG_S:
        return 0.0
    return max(0.0, 1.0 - (age_s - start) / WATCHDOG_RAMP_S)


@dataclass(frozen=True, slots=True)
class LoopOutput:
    """What the loop last did: handle state, command it mapped, force it rendered."""

    handle: HandleState = ZERO_STATE
    v_mps: float = 0.0
    omega_radps: float = 0.0
    fx_n: float = 0.0
    fy_n: float = 0.0
    grip_presses: int = 0
    ack_seq: int = -1
    gain: float = 0.0
    t_mono: float = 0.0


class ForceLaw:
    """The per-iteration force computation with its filter and ramp state (no I/O)."""

    def __init__(self, params: MappingParams, max_force_n: float, centring_always: bool) -> None:
        self.params = params
        self.max_force_n = max_force_n
        self.centring_always = centring_always
        self._filt: tuple[float, float] | None = None
        self._filt_t = 0.0
        self._enabled_since: float | None = None
        self._epoch = -1
        self._haptic_prev = False

    def reset(self) -> None:
        """Forget the filter and the ramp (after a reconnect or a fault)."""
        self._filt = None
        self._enabled_since = None
        self._haptic_prev = False

    def compute(
        self,
        now_mono: float,
        handle: HandleState,
        tick: ServerTick | None,
        tick_mono: float,
        config: ServerConfig,
        config_received: bool,
        connected: bool,
        epoch: int,
    ) -> tuple[float, float, float, float, float]:
        """(fx_n, fy_n, gain, u_v_mps, u_omega_radps) for this iteration."""
        u_v, u_w = axes_to_command(handle.axes, self.params, config)
        if epoch != self._epoch:
            self._epoch = epoch
            self.reset()
        if tick is None or not connected or handle.status == "fault":
            self.reset()
            return 0.0, 0.0, 0.0, u_v, u_w
        if tick.haptic_enabled and not self._haptic_prev:
            self._enabled_since = None  # fade the guidance in
        self._haptic_prev = tick.haptic_enabled
        if not tick.haptic_enabled:
            self._filt = None
            if not self.centring_always:
                self._enabled_since = None
                return 0.0, 0.0, 0.0, u_v, u_w
        # Smooth the setpoint: local law filters v_opt, server law filters the server's force.
        target = (
            (tick.vopt_v_mps, tick.vopt_omega_radps) if config_received else (tick.fx_n, tick.fy_n)
        )
        if self._filt is None:
            self._filt = target
        else:
            dt = max(0.0, min(0.05, now_mono - self._filt_t))
            a = 1.0 - math.exp(-dt / SMOOTH_TAU_S)
            self._filt = (
                self._filt[0] + a * (target[0] - self._filt[0]),
                self._filt[1] + a * (target[1] - self._filt[1]),
            )
        self._filt_t = now_mono
        fx = fy = 0.0
        if tick.haptic_enabled:
            if config_received:
                fx, fy = guidance_force(u_v, u_w, self._filt[0], self._filt[1], config)
            else:
                fx, fy = self._filt
        if tick.haptic_enabled or self.centring_always:
            cx, cy = centring_force(handle.axes, self.params)
            fx, fy = fx + cx, fy + cy
        fx, fy = saturate(fx, fy, min(config.force_max_n, self.max_force_n))
        if self._enabled_since is None:
            self._enabled_since = now_mono
        ramp = min(1.0, (now_mono - self._enabled_since) / ENABLE_RAMP_S)
        gain = ramp * watchdog_gain(now_mono - tick_mono)
        return fx * gain, fy * gain, gain, u_v, u_w


class ForceLoop:
    """Runs `ForceLaw` against a device at `rate_hz` in its own thread; always exits at zero force.

    `stats_*` deques hold loop periods (s) and setpoint ages (s, server send time to the first
    iteration using that tick) for the status line and the bench.
    """

    def __init__(
        self,
        device: Device,
        box: SetpointBox,
        params: MappingParams | None = None,
        rate_hz: float = LOOP_HZ,
        centring_always: bool = False,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
        history: int = 120_000,
        realtime: bool = False,
    ) -> None:
        self.device = device
        self.box = box
        self.params = params or MappingParams()
        self.period_s = 1.0 / rate_hz
        self.law = ForceLaw(self.params, device.max_force_n, centring_always)
        self._clock, self._wall, self._sleep = clock, wall, sleep
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._handle = ZERO_STATE
        self._grip_presses = 0
        self._grip_down_at: float | None = None
        self._grip_state = False
        self._last_seq = -1
        self._device_ok = True
        self._next_reopen = 0.0
        self.output = LoopOutput()
        self.periods_s: deque[float] = deque(maxlen=history)
        self.setpoint_ages_s: deque[float] = deque(maxlen=history)
        self.step_s: deque[float] = deque(maxlen=history)
        self.iterations = 0
        self.zero_since_mono: float | None = 0.0
        """Monotonic time since which the rendered force has been exactly zero (None: not zero)."""
        self.error: BaseException | None = None
        self.realtime = realtime
        """Ask for SCHED_FIFO priority for the loop thread (best effort, needs CAP_SYS_NICE)."""
        self.realtime_priority = False
        self._prev_switch: float | None = None

    # --- one iteration -------------------------------------------------------------------

    def step(self, now_mono: float) -> LoopOutput:
        """One loop iteration (public for tests): compute, render, read back."""
        tick, tick_mono, config, config_received, connected, epoch = self.box.snapshot()
        handle = self._handle
        if not self._device_ok:
            handle = HandleState(status="fault")
        fx, fy, gain, u_v, u_w = self.law.compute(
            now_mono, handle, tick, tick_mono, config, config_received, connected, epoch
        )
        if not self._device_ok:
            fx = fy = 0.0
            u_v = u_w = 0.0
            self._try_reopen(now_mono)
        else:
            try:
                self._handle = self.device.exchange(fx, fy)
            except DeviceError as exc:
                self._device_failed(exc, now_mono)
                fx = fy = 0.0
                u_v = u_w = 0.0
        if tick is not None and tick.seq != self._last_seq:
            self._last_seq = tick.seq
            self.setpoint_ages_s.append(self._wall() - tick.sent_s)
        self._count_grip(self._handle, now_mono)
        if fx == 0.0 and fy == 0.0:
            if self.zero_since_mono is None:
                self.zero_since_mono = now_mono
        else:
            self.zero_since_mono = None
        out = LoopOutput(
            handle=self._handle if self._device_ok else HandleState(status="fault"),
            v_mps=u_v,
            omega_radps=u_w,
            fx_n=fx,
            fy_n=fy,
            grip_presses=self._grip_presses,
            ack_seq=self._last_seq,
            gain=gain,
            t_mono=now_mono,
        )
        self.output = out
        self.iterations += 1
        return out

    def _count_grip(self, handle: HandleState, now: float) -> None:
        down = bool(handle.buttons & GRIP_BIT)
        if down and not self._grip_state:
            if self._grip_down_at is None or now - self._grip_down_at >= GRIP_DEBOUNCE_S:
                self._grip_presses += 1
            self._grip_down_at = now
        self._grip_state = down

    def _device_failed(self, exc: DeviceError, now: float) -> None:
        self.error = exc
        self._device_ok = False
        self._handle = HandleState(status="fault")
        self._next_reopen = now + REOPEN_EVERY_S
        with contextlib.suppress(Exception):  # the device is gone; closing is best effort
            self.device.close()

    def _try_reopen(self, now: float) -> None:
        if now < self._next_reopen:
            return
        self._next_reopen = now + REOPEN_EVERY_S
        try:
            self.device.open()
            self._handle = self.device.exchange(0.0, 0.0)
        except DeviceError as exc:
            self.error = exc
            return
        self._device_ok = True
        self.law.reset()

    # --- the thread ----------------------------------------------------------------------

    def run(self) -> None:
        """Loop until `stop()`; the device is left at zero force and closed whatever happens."""
        if self.realtime:
            self.realtime_priority = try_realtime_priority(LOOP_PRIORITY)
        try:
            next_t = self._clock()
            last = None
            while not self._stop.is_set():
                t0 = self._clock()
                if last is not None:
                    self.periods_s.append(t0 - last)
                last = t0
                self.step(t0)
                self.step_s.append(self._clock() - t0)
                next_t += self.period_s
                delay = next_t - self._clock()
                if delay > 0.0:
                    self._sleep(delay)
                else:
                    self._sleep(0.0)  # always yield, even when late
                    if delay < -0.1:  # far behind (suspended?): resynchronise, do not burst
                        next_t = self._clock()
        except BaseException as exc:
            self.error = exc
            raise
        finally:
            self.safe_stop_device()

    def safe_stop_device(self) -> None:
        """Zero force and close the device (best effort; never raises)."""
        last = self.output
        self.output = LoopOutput(
            handle=self._handle,
            grip_presses=last.grip_presses,
            ack_seq=last.ack_seq,
            t_mono=self._clock(),
        )
        self.zero_since_mono = self.zero_since_mono or self._clock()
        # BaseException too: a second Ctrl-C during shutdown must not skip the close.
        with contextlib.suppress(BaseException):
            if self._device_ok:
                self.device.exchange(0.0, 0.0)
        with contextlib.suppress(BaseException):
            self.device.close()

    def start(self) -> None:
        """Start the loop thread (the GIL switch interval is shortened for timely wake-ups)."""
        self._prev_switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._prev_switch, 0.0001))
        self._thread = threading.Thread(target=self.run, name="force-loop", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the loop and wait: on return the device has been commanded zero and closed."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self._prev_switch is not None:  # leave the process as we found it
            sys.setswitchinterval(self._prev_switch)
            self._prev_switch = None

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()
