"""The technique's call (men, kote, dō, tsuki): clips made at start-up, played and written as a track.

Under the ROBO-剣 rules a hit scores only with the matching declaration,
called out before the strike (robo-ken-rules.md section 2). Here:

* :func:`render_clips` makes the four calls once, at start-up: spoken by the
  operating system's speech engine (``espeak-ng --stdout``, 16-bit PCM WAV) or
  read from the team's own WAV clips named in the scenario (:class:`CallConfig`).
* :class:`AlsaPlayer` plays them on an ALSA device through one ``aplay``
  process started at start-up, fed raw PCM on a pipe by a thread that keeps
  the stream running with silence, so a call is on the wire at the next
  10 ms chunk instead of after a process start and a device open.
* :class:`CallTrack` writes the calls as one WAV file whose timeline is the
  bout's (simulation and hardware-in-the-loop: the calls beside the log).

No audio device (``aplay`` cannot open it, or dies later) is
:class:`AudioUnavailable`; what then happens to a strike is the scenario's
``no_audio`` ("hold": not struck, "strike": struck with a warning).
"""


import io
import logging
import shutil
import subprocess
import threading
import time
import wave
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shunjun_drake import atomic
from shunjun_drake.config import check, spec
from shunjun_drake.errors import ConfigError, ModelFileError, ShunjunError
from shunjun_drake.rules import TECHNIQUES

log = logging.getLogger(__name__)

#: What espeak-ng says for each technique (Japanese voice).
DEFAULT_WORDS = {"men": "めん", "kote": "こて", "do": "どう", "tsuki": "つき"}


class AudioUnavailable(ShunjunError, OSError):
    """The audio device cannot be opened or stopped playing."""


@dataclass
class CallConfig:
    """How the robot calls its technique before each strike (the scenario's `calls:` block)."""
    # "espeak": spoken by espeak-ng at start-up; "clips": the WAV files in `clips`.
    source: str = field(default="espeak", metadata=spec(choices=("espeak", "clips")))
    # Technique -> a 16-bit PCM WAV file (source "clips"; relative to the working directory).
    clips: dict[str, str] = field(default_factory=dict)
    # espeak-ng voice and the words it says for each technique.
    voice: str = field(default="ja", metadata=spec(nonempty=True))
    words: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_WORDS))
    # espeak-ng speaking rate [words per minute].
    speed_wpm: int = field(default=260, metadata=spec(80, 500, "wpm"))
    # ALSA device the calls are played on ("default"; "null" plays into nothing).
    device: str = field(default="default", metadata=spec(nonempty=True))
    # Rate of the played stream and of the written track [Hz].
    sample_rate_hz: int = field(default=22050, metadata=spec(
        choices=(8000, 16000, 22050, 44100, 48000), unit="Hz"))
    # Length of one chunk the player writes, and the ALSA buffer it asks for [s].
    chunk_s: float = field(default=0.005, metadata=spec(0.001, 0.05, "s"))
    # Without an audio device: "hold" (the strike is not made) or "strike" (with a warning).
    no_audio: str = field(default="hold", metadata=spec(choices=("hold", "strike")))

    def cross_checks(self):
        for name in (self.clips if self.source == "clips" else self.words):
            if name not in TECHNIQUES:
                yield ("clips" if self.source == "clips" else "words"), (
                    f"unknown technique {name!r}; valid: {list(TECHNIQUES)}")
        if self.source == "clips":
            missing = [t for t in TECHNIQUES if t not in self.clips]
            if missing:
                yield "clips", f"no clip for {missing}: name a WAV file for every technique"

    def validate(self, source: str = "CallConfig") -> "CallConfig":
        return check(self, source, fix="Fix it in the scenario's `calls:` block.")


@dataclass
class Clip:
    """One call, mono 16-bit samples at `rate_hz`."""
    technique: str
    samples: np.ndarray
    rate_hz: int

    @property
    def duration_s(self) -> float:
        return len(self.samples) / self.rate_hz


def _read_wav(data: bytes | str | Path, what: str, rate_hz: int) -> np.ndarray:
    """Mono int16 samples at rate_hz from a 16-bit PCM WAV (bytes or a path)."""
    try:
        with wave.open(io.BytesIO(data) if isinstance(data, bytes) else str(data)) as w:
            if w.getsampwidth() != 2:
                raise ConfigError(f"{what}: {8 * w.getsampwidth()}-bit samples; the calls need "
                                  f"16-bit PCM WAV (sox IN -b 16 OUT.wav)")
            rate, channels = w.getframerate(), w.getnchannels()
            x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2")
    except (wave.Error, EOFError) as e:
        raise ConfigError(f"{what}: not a PCM WAV file ({e}); convert it with sox") from e
    except FileNotFoundError as e:
        raise ModelFileError(f"{what}: no such file; name an existing WAV clip") from e
    x = x.reshape(-1, channels).mean(axis=1)
    if rate != rate_hz and len(x) > 1:
        n = max(1, int(round(len(x) * rate_hz / rate)))
        x = np.interp(np.linspace(0, len(x) - 1, n), np.arange(len(x)), x)
    if not len(x):
        raise ConfigError(f"{what}: the clip is empty")
    return np.round(x).astype(np.int16)


def render_clips(config: CallConfig) -> dict[str, Clip]:
    """The four calls, made now (espeak-ng or the team's clips).

    Raises:
        ConfigError: espeak-ng is missing or fails, or a clip is not a 16-bit PCM WAV.
        ModelFileError: a clip file does not exist.
    """
    config.validate()
    out = {}
    for technique in TECHNIQUES:
        if config.source == "clips":
            x = _read_wav(Path(config.clips[technique]), f"calls.clips.{technique} "
                          f"({config.clips[technique]})", config.sample_rate_hz)
        else:
            exe = shutil.which("espeak-ng")
            if exe is None:
                raise ConfigError("espeak-ng is not installed (apt-get install espeak-ng); or "
                                  "name your own WAV clips with `calls: {source: clips, ...}`")
            word = config.words.get(technique, DEFAULT_WORDS[technique])
            r = subprocess.run([exe, "-v", config.voice, "-s", str(config.speed_wpm),
                                "--stdout", word], capture_output=True, timeout=30)
            if r.returncode != 0 or not r.stdout:
                raise ConfigError(f"espeak-ng could not say {word!r} with voice "
                                  f"{config.voice!r}: {r.stderr.decode(errors='replace')[:200]}"
                                  f"; `espeak-ng --voices` lists the voices")
            x = _read_wav(r.stdout, f"espeak-ng's {technique}", config.sample_rate_hz)
        out[technique] = Clip(technique, x, config.sample_rate_hz)
    return out


class AlsaPlayer:
    """One ``aplay`` on an ALSA device, fed raw 16-bit mono PCM on a pipe in real time.

    A feeder thread writes one `chunk_s` of sound every `chunk_s` (silence when
    no call plays), so the stream never drains and a call starts at the next
    chunk. :meth:`play` returns the wall-clock latency until its first chunk
    was written [s], plus the ALSA buffer it waits behind.

    Raises:
        AudioUnavailable: aplay is missing or cannot open the device.
    """

    #: How long start-up waits to see whether aplay opens the device [s].
    OPEN_WAIT_S = 0.3

    def __init__(self, config: CallConfig, clips: dict[str, Clip]):
        exe = shutil.which("aplay")
        if exe is None:
            raise AudioUnavailable("aplay is not installed (apt-get install alsa-utils)")
        self._clips = clips
        self._rate = config.sample_rate_hz
        self._chunk = max(1, int(round(config.chunk_s * self._rate)))
        self.buffer_s = 2 * self._chunk / self._rate
        us = int(self.buffer_s * 1e6)
        self._proc = subprocess.Popen(
            [exe, "-q", "-D", config.device, "-t", "raw", "-f", "S16_LE", "-c", "1",
             "-r", str(self._rate), f"--buffer-time={us}", f"--period-time={us // 2}"],
            stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        self._lock = threading.Lock()
        self._queue: list[np.ndarray] = []
        self._started = threading.Event()
        self._first_write_s = 0.0
        self.error: str | None = None
        self._running = True
        self._thread = threading.Thread(target=self._feed, name="call-player", daemon=True)
        self._thread.start()
        try:
            self._proc.wait(self.OPEN_WAIT_S)
        except subprocess.TimeoutExpired:
            return                       # still running: the device is open
        err = self._proc.stderr.read().decode(errors="replace").strip().splitlines()
        self.close()
        raise AudioUnavailable(f"aplay cannot play on ALSA device {config.device!r}: "
                               f"{err[-1] if err else 'it exited'}; check `aplay -l`, or set the scenario's "
                               f"calls.no_audio")

    def _feed(self) -> None:
        silence = np.zeros(self._chunk, dtype="<i2")
        next_s = time.perf_counter()
        while self._running:
            with self._lock:
                chunk = self._queue.pop(0) if self._queue else silence
                first = chunk is not silence and not self._started.is_set()
            try:
                self._proc.stdin.write(chunk.tobytes())
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError, ValueError) as e:
                self.error = f"aplay stopped: {e}"
                self._running = False
                self._started.set()
                return
            if first:
                self._first_write_s = time.perf_counter()
                self._started.set()
            next_s += self._chunk / self._rate
            time.sleep(max(0.0, next_s - time.perf_counter()))

    def play(self, technique: str) -> float:
        """Start the call now; its latency [s] (the wait for its first chunk and the buffer).

        Raises:
            AudioUnavailable: the player has stopped.
        """
        if self.error or self._proc.poll() is not None:
            raise AudioUnavailable(self.error or "aplay has exited")
        x = self._clips[technique].samples
        t0 = time.perf_counter()
        with self._lock:
            self._started.clear()
            self._queue = [x[i:i + self._chunk] for i in range(0, len(x), self._chunk)]
        self._started.wait(1.0)
        if self.error:
            raise AudioUnavailable(self.error)
        return self._first_write_s - t0 + self.buffer_s

    def close(self) -> None:
        self._running = False
        self._thread.join(1.0)
        if self._proc.poll() is None:
            try:
                self._proc.stdin.close()
            except OSError:
                pass
            self._proc.terminate()
        self._proc.wait(2.0)


class CallTrack:
    """The calls on the bout's timeline, written as one mono 16-bit WAV file."""

    def __init__(self, clips: dict[str, Clip]):
        self._clips = clips
        self._rate = next(iter(clips.values())).rate_hz
        self.calls: list[tuple[float, str]] = []

    def add(self, technique: str, start_s: float) -> float:
        """Put a call at bout time start_s; returns when it ends [s]."""
        self.calls.append((float(start_s), technique))
        return start_s + self._clips[technique].duration_s

    def samples(self, duration_s: float) -> np.ndarray:
        """The track, `duration_s` long (longer if a call runs past it)."""
        end = max([duration_s] + [t + self._clips[k].duration_s for t, k in self.calls])
        out = np.zeros(int(np.ceil(end * self._rate)), dtype=np.int32)
        for t, k in self.calls:
            x = self._clips[k].samples
            i = int(round(t * self._rate))
            out[i:i + len(x)] += x
        return np.clip(out, -32768, 32767).astype("<i2")

    def write(self, path: str | Path, duration_s: float) -> Path:
        """Write the track to `path` (whole, atomically)."""
        buf = io.BytesIO()
        with wave.open(buf, "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(self._rate)
            w.writeframes(self.samples(duration_s).tobytes())
        return atomic.write_bytes(path, buf.getvalue())
