"""Who may say what on the fleet's network: the fleet's keys, signed orders and authenticated streams.

Every message of an authenticated fleet carries a trailer that proves who sent it, to which key, and
when; a receiver refuses, and counts, every message whose trailer is missing, wrong, stale or seen
before. Which principal may send on a key is fixed by the key alone (:func:`rule`), never by what a
message says about itself:

=======================================  ===========  =============================================
key (after ``roverbed/<fleet>/``)         sender       proof
=======================================  ===========  =============================================
``rover/<id>/plan``, ``rover/<id>/command``,  base     Ed25519 signature by the base (an *order*:
``command``, ``base/heartbeat``,             every program can check it, only the base
``neighbours``                                         can make it)
``rover/<id>/state``, ``rover/<id>/heartbeat``  rover <id>  HMAC-SHA256 under the key rover <id>
                                                       shares with the base
``rover/<id>/wheels``                     rover <id>   HMAC under the key rover <id> shares with the world
``rover/<id>/sensor``                     world        HMAC under the key the world shares with rover <id>
``world/truth``                           world        HMAC under the key the world shares with the base
an external fix's key (told the rover)    positioning  HMAC under the key the positioning bridge shares
                                                       with that rover
=======================================  ===========  =============================================

Orders are few (plans, commands, the base's heartbeat at 5 Hz, the neighbours' states it relays at
20 Hz for the rovers' collision avoidance) and signed, so that holding a rover's keys gives no power
over the other rovers — not even to make a phantom neighbour that steers them aside. Either end of a
stream's link could make the other end's messages on it (the key is theirs), and neither gains by it: the world moves the bodies anyway, a
rover's program could report any state of its own rover anyway. Streams are many (a sample, a wheel command and a state per
rover per step) and have exactly one receiver, so a MAC under the key the two ends share suffices: an
Ed25519 check costs about 140 µs on the machines this was measured on, an HMAC about 3 µs.

A batch (``roverbed/<fleet>/batch/<kind>/<block>``, :func:`roverbed.fleet.messages.batch_key`: the
streams of one step, one Zenoh message per block of ten rovers) is a container, not a message: it
carries no proof of its own; each entry inside is sealed for its own key as above and opened, checked
and refused or accepted alone, as if it had come on that key.

The trailer: ``<message JSON>\\n{"s":"<sender session>","n":<seq>,"t":<µs of the epoch>,"x":"<tag>"}``
(and ``"e":1`` when the body is encrypted). The tag covers a version string, the key expression, the
session, the sequence number, the time, the encryption flag and the message's bytes: a message cannot
be moved to another key, and its time cannot be changed. A sender may encrypt plans and states
(``--encrypt``): ChaCha20-Poly1305 under the key the rover shares with the base, so that a listener
without the keys cannot read where the rovers are sent or where they are.
Replays: a receiver refuses a message more than :data:`FRESH_S` from its own clock (clocks of a fleet
are kept in step, as its time stamps already need) and one whose (session, sequence number) it has
seen on that key (a 64-message window per sender session and key, as IPsec's, so that two publishers
of one program may overtake each other).

The fleet's keys live in one directory made by :func:`init_keys` (``roverbed keys init``):
``fleet.toml`` (public: the fleet's name and the base's public key), ``base.key``, ``world.key``,
``positioning.key`` and ``rover-<id>.key`` (secret, mode 0600). Each program needs only its own file
and ``fleet.toml``: copy those to the machine that runs it. The base, the world and the positioning
bridge each hold a secret from which the key they share with each rover is derived
(``HMAC(secret, "rover:<id>")``), so :func:`add_rovers` gives new rovers keys without touching
the others' files.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import itertools
import os
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

__all__ = ["AuthError", "Credentials", "Authenticator", "rule", "init_keys", "add_rovers", "load_credentials", "fleet_of_keys", "secret_link",
           "fingerprint", "FRESH_S", "REFUSALS", "HUBS"]

FRESH_S = 10.0
"""A message stamped further than this from the receiver's clock is refused as stale, s."""

_WINDOW = 64
_MAX_TRAILER = 200
_MAX_REPLAY_ENTRIES = 100_000
_VERSION = b"roverbed-auth-1"
_TAG_BYTES = 16  # HMAC-SHA256 cut to 128 bits (RFC 2104 §5)

HUBS = ("base", "world", "positioning")
"""The principals that share a key with every rover."""

REFUSALS = ("unauthenticated", "malformed", "forged", "stale", "replayed", "unauthorized")
"""Why an authenticated bus refuses a message: no trailer; a trailer that does not parse; a tag or
signature that does not check; a time too far from the receiver's clock; a message seen before; a key
this program has no rule or no key for."""


class AuthError(ValueError):
    """A message refused by the authentication; ``category`` is one of :data:`REFUSALS`."""

    def __init__(self, category: str, reason: str):
        super().__init__(reason)
        self.category = category


class _Trailer(msgspec.Struct, forbid_unknown_fields=True):
    s: str
    n: int
    t: int
    x: str
    e: int = 0  # 1: the body is encrypted


_TRAILER = msgspec.json.Decoder(_Trailer)


@functools.lru_cache(maxsize=65_536)  # asked for every message: the keys of a fleet are few (bounded anyway)
def rule(fleet: str, key_expr: str) -> tuple[str, str, str] | None:
    """Who may send on ``key_expr``: ``("sig", "base", "")`` for an order signed by the base, or
    ``("mac", hub, peer)`` for a stream authenticated by the key ``hub`` shares with ``peer``
    (``"rover:<id>"`` or ``"world"``); None for a key outside the fleet's fixed ones (the module's
    table)."""
    prefix = f"roverbed/{fleet}/"
    if not key_expr.startswith(prefix):
        return None
    p = key_expr[len(prefix):].split("/")
    if p == ["command"] or p == ["base", "heartbeat"] or p == ["neighbours"]:
        return ("sig", "base", "")
    if p == ["world", "truth"]:
        return ("mac", "base", "world")
    if len(p) == 3 and p[0] == "rover" and p[1].isascii() and p[1].isdigit() and p[1] == str(int(p[1])):
        rover = f"rover:{int(p[1])}"
        if p[2] in ("plan", "command"):
            return ("sig", "base", "")
        if p[2] in ("state", "heartbeat"):
            return ("mac", "base", rover)
        if p[2] in ("wheels", "sensor"):
            return ("mac", "world", rover)
    return None


def secret_link(fleet: str, key_expr: str) -> tuple[str, str] | None:
    """The key a message on ``key_expr`` is encrypted under when its sender encrypts: plans and
    states (``rover/<id>/plan``, ``rover/<id>/state``) under the key rover <id> shares with the
    base; None for the others (commands, samples, wheel commands and truth are not secrets)."""
    prefix = f"roverbed/{fleet}/rover/"
    if not key_expr.startswith(prefix):
        return None
    p = key_expr[len(prefix):].split("/")
    if len(p) == 2 and p[0].isascii() and p[0].isdigit() and p[0] == str(int(p[0])) and p[1] in ("plan", "state"):
        return ("base", f"rover:{int(p[0])}")
    return None


def _nonce(s: str, n: int) -> bytes:
    return hashlib.sha256(f"{s}|{n}".encode()).digest()[:12]  # sessions are random: unique per key


def _derive(secret: bytes, peer: str) -> bytes:
    return hmac.digest(secret, b"roverbed-link:" + peer.encode(), "sha256")


@dataclass
class Credentials:
    """What one program holds: the fleet's name and the base's public key (everyone), the base's
    signing key (the base only), the secrets of the hubs it is (base, world, positioning) and the
    keys it shares with hubs (a rover: one per hub; the world: the one it shares with the base)."""

    fleet: str
    base_public: bytes
    signing: bytes | None = None
    hubs: dict[str, bytes] = field(default_factory=dict)
    links: dict[tuple[str, str], bytes] = field(default_factory=dict)

    derived: dict[tuple[str, str], bytes] = field(default_factory=dict, repr=False, compare=False)

    def link(self, hub: str, peer: str) -> bytes | None:
        """The key ``hub`` shares with ``peer``, if this program holds it (a hub's derived once per peer)."""
        secret = self.hubs.get(hub)
        if secret is None:
            return self.links.get((hub, peer))
        k = self.derived.get((hub, peer))
        if k is None:
            k = _derive(secret, peer)
            if len(self.derived) < 100_000:  # a peer per rover; whatever keys arrive, bounded
                self.derived[(hub, peer)] = k
        return k


class Authenticator:
    """Seals outgoing and opens incoming messages for one program (one sender session).
    ``encrypt``: plans and states it sends are encrypted too (ChaCha20-Poly1305 under the key of
    :func:`secret_link`), so that only the rover and the base read them; it reads encrypted
    messages whether or not it encrypts its own."""

    def __init__(self, credentials: Credentials, *, clock=time.time, encrypt: bool = False):
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

        self.credentials = credentials
        self.clock = clock
        self.encrypt = bool(encrypt)
        self._session = secrets.token_hex(8)
        self._seq = itertools.count(1)
        self._public = Ed25519PublicKey.from_public_bytes(credentials.base_public)
        self._signer = (Ed25519PrivateKey.from_private_bytes(credentials.signing)
                        if credentials.signing is not None else None)
        self._seen: dict[tuple[str, str], list] = {}  # (key, session) -> [highest n, window bits, last t]
        self._lock = threading.Lock()

    @staticmethod
    def _data(key_expr: str, s: str, n: int, t: int, e: int, body: bytes) -> bytes:
        return b"\n".join((_VERSION, key_expr.encode(), f"{s}|{n}|{t}|{e}".encode(), body))

    def seal(self, key_expr: str, body: bytes, *, link: tuple[str, str] | None = None) -> bytes:
        """``body`` with its trailer for ``key_expr``; ``link`` (hub, peer) for a key outside the
        fixed ones (an external fix's). ValueError if this program may not send on the key."""
        how = rule(self.credentials.fleet, key_expr) if link is None else ("mac", *link)
        if how is None:
            raise ValueError(f"no rule says who sends on {key_expr}; give the link")
        n, t = next(self._seq), int(self.clock() * 1e6)
        secret = secret_link(self.credentials.fleet, key_expr) if self.encrypt and link is None else None
        e = 0
        if secret is not None:
            from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

            k = self.credentials.link(*secret)
            if k is None:
                raise ValueError(f"this program holds no key for {secret[0]} ↔ {secret[1]} (to encrypt on {key_expr})")
            body, e = ChaCha20Poly1305(k).encrypt(_nonce(self._session, n), body, key_expr.encode()), 1
        data = self._data(key_expr, self._session, n, t, e, body)
        if how[0] == "sig":
            if self._signer is None:
                raise ValueError(f"only the base may send on {key_expr} (this program holds no signing key)")
            tag = self._signer.sign(data).hex()
        else:
            k = self.credentials.link(how[1], how[2])
            if k is None:
                raise ValueError(f"this program holds no key for {how[1]} ↔ {how[2]} (to send on {key_expr})")
            tag = hmac.digest(k, data, "sha256")[:_TAG_BYTES].hex()
        return b"%s\n{\"s\":\"%s\",\"n\":%d,\"t\":%d,\"x\":\"%s\"%s}" % (
            body, self._session.encode(), n, t, tag.encode(), b',"e":1' if e else b"")

    def open(self, key_expr: str, payload: bytes, *, link: tuple[str, str] | None = None) -> bytes:
        """The message's bytes, once its trailer proves it came from the key's sender, fresh and
        not seen before; :class:`AuthError` otherwise."""
        cut = payload.rfind(b"\n")
        if cut < 0:
            raise AuthError("unauthenticated", "no authentication trailer")
        body, raw = payload[:cut], payload[cut + 1:]
        if len(raw) > _MAX_TRAILER:
            raise AuthError("malformed", f"authentication trailer of {len(raw)} bytes")
        try:
            tr = _TRAILER.decode(raw)
        except msgspec.DecodeError:  # its text may echo what the sender put there: not repeated
            raise AuthError("malformed", "authentication trailer unreadable") from None
        how = rule(self.credentials.fleet, key_expr) if link is None else ("mac", *link)
        if how is None:
            raise AuthError("unauthorized", "no rule says who may send on this key")
        if not (0 < len(tr.s) <= 32 and 0 <= tr.n < 2 ** 63 and 0 <= tr.t < 2 ** 62 and tr.e in (0, 1)):
            raise AuthError("malformed", "authentication trailer out of range")
        data = self._data(key_expr, tr.s, tr.n, tr.t, tr.e, body)
        try:
            tag = bytes.fromhex(tr.x)
        except ValueError:
            raise AuthError("malformed", "authentication tag not hex") from None
        if how[0] == "sig":
            from cryptography.exceptions import InvalidSignature

            try:
                self._public.verify(tag, data)
            except InvalidSignature:
                raise AuthError("forged", "signature is not the base's") from None
        else:
            k = self.credentials.link(how[1], how[2])
            if k is None:
                raise AuthError("unauthorized", f"this program holds no key for {how[1]} ↔ {how[2]}")
            if not hmac.compare_digest(hmac.digest(k, data, "sha256")[:_TAG_BYTES], tag):
                raise AuthError("forged", f"tag does not check under the key {how[1]} shares with {how[2]}")
        now = self.clock()
        t = tr.t * 1e-6
        if abs(now - t) > FRESH_S:
            raise AuthError("stale", f"stamped {now - t:+.1f} s from this clock (more than {FRESH_S:g} s)")
        self._check_replay((key_expr, tr.s), tr.n, now)
        if tr.e:
            body = self._decrypt(key_expr, tr, body)
        return body

    def _decrypt(self, key_expr: str, tr: _Trailer, body: bytes) -> bytes:
        from cryptography.exceptions import InvalidTag
        from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

        secret = secret_link(self.credentials.fleet, key_expr)
        k = None if secret is None else self.credentials.link(*secret)
        if k is None:
            raise AuthError("unauthorized", "an encrypted message this program holds no key to read")
        try:
            return ChaCha20Poly1305(k).decrypt(_nonce(tr.s, tr.n), body, key_expr.encode())
        except InvalidTag:
            raise AuthError("forged", "an encrypted message that does not decrypt") from None

    def _check_replay(self, k: tuple[str, str], n: int, now: float) -> None:
        with self._lock:
            e = self._seen.get(k)
            if e is None:
                if len(self._seen) >= _MAX_REPLAY_ENTRIES:
                    self._seen = {kk: v for kk, v in self._seen.items() if now - v[2] <= FRESH_S}
                    if len(self._seen) >= _MAX_REPLAY_ENTRIES:
                        raise AuthError("unauthorized", "too many senders at once")
                self._seen[k] = [n, 1, now]
                return
            top, bits = e[0], e[1]
            if n > top:
                shift = n - top
                e[0], e[1] = n, ((bits << shift) | 1) & ((1 << _WINDOW) - 1) if shift < _WINDOW else 1
            else:
                back = top - n
                if back >= _WINDOW or bits >> back & 1:
                    raise AuthError("replayed", f"message {n} of sender {k[1]} seen before (or too old)")
                e[1] = bits | (1 << back)
            e[2] = now


# --- the key directory ---------------------------------------------------------------------------------

def _write_secret(path: Path, text: str, force: bool) -> None:
    if path.exists() and not force:
        raise FileExistsError(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def _rover_file(d: Path, rover: int) -> Path:
    return d / f"rover-{int(rover)}.key"


def init_keys(directory: str | Path, fleet: str, rovers, *, force: bool = False) -> list[Path]:
    """Make a fleet's keys in ``directory`` (created, mode 0700): ``fleet.toml``, ``base.key``,
    ``world.key``, ``positioning.key`` and one ``rover-<id>.key`` per id of ``rovers``. Refuses to
    overwrite existing keys unless ``force``. Returns the files written."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from .messages import key

    key(fleet)  # the fleet's name is a valid key part
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    if not force:
        for name in ("fleet.toml", "base.key", "world.key", "positioning.key"):
            if (d / name).exists():
                raise FileExistsError(d / name)
    sk = Ed25519PrivateKey.generate()
    raw = serialization.Encoding.Raw
    seed = sk.private_bytes(raw, serialization.PrivateFormat.Raw, serialization.NoEncryption())
    pub = sk.public_key().public_bytes(raw, serialization.PublicFormat.Raw)
    hub = {h: secrets.token_bytes(32) for h in HUBS}
    written = []
    fleet_file = d / "fleet.toml"
    fleet_file.write_text(f'# the fleet\'s public part: every program needs it\nfleet = "{fleet}"\n'
                          f'base_public = "{pub.hex()}"\n')
    written.append(fleet_file)
    _write_secret(d / "base.key", f'role = "base"\nsigning = "{seed.hex()}"\nsecret = "{hub["base"].hex()}"\n', force)
    _write_secret(d / "world.key", f'role = "world"\nsecret = "{hub["world"].hex()}"\n'
                                   f'base = "{_derive(hub["base"], "world").hex()}"\n', force)
    _write_secret(d / "positioning.key", f'role = "positioning"\nsecret = "{hub["positioning"].hex()}"\n', force)
    written += [d / "base.key", d / "world.key", d / "positioning.key"]
    written += add_rovers(d, rovers, force=force)
    return written


def add_rovers(directory: str | Path, rovers, *, force: bool = False) -> list[Path]:
    """Keys for more rovers of the fleet in ``directory`` (made by :func:`init_keys`, whose base,
    world and positioning keys must be there). Returns the files written."""
    d = Path(directory)
    hub = {h: bytes.fromhex(_read_key(d / f"{h}.key", h)["secret"]) for h in HUBS}
    written = []
    for r in rovers:
        r = int(r)
        links = "".join(f'{h} = "{_derive(hub[h], f"rover:{r}").hex()}"\n' for h in HUBS)
        _write_secret(_rover_file(d, r), f'role = "rover"\nrover = {r}\n{links}', force)
        written.append(_rover_file(d, r))
    return written


def _read_key(path: Path, role: str) -> dict:
    from .._validate import InputError, read_toml

    if not path.is_file():
        raise InputError(f"{path}: no such key file (make the fleet's keys with `roverbed keys init`)")
    table, _ = read_toml(path, "key file")
    where = str(path)
    if table.get("role") != role.split(":")[0]:
        raise InputError(f"{where}: not a {role} key file (role = {table.get('role')!r})")
    for k, v in table.items():
        if k not in ("role", "rover") and not (isinstance(v, str) and len(v) == 64 and _is_hex(v)):
            raise InputError(f"{where}.{k}: expected 64 hex digits")
    return table


def _is_hex(text: str) -> bool:
    try:
        bytes.fromhex(text)
    except ValueError:
        return False
    return True


def fleet_of_keys(directory: str | Path) -> str:
    """The fleet name in a key directory's ``fleet.toml``."""
    from .._validate import InputError, read_toml

    path = Path(directory) / "fleet.toml"
    if not path.is_file():
        raise InputError(f"{directory}: no fleet.toml (make the fleet's keys with `roverbed keys init`)")
    table, _ = read_toml(path, "fleet key file")
    where = str(path)
    if not isinstance(table.get("fleet"), str):
        raise InputError(f"{where}: missing field 'fleet'")
    return table["fleet"]


def load_credentials(directory: str | Path, fleet: str, role) -> Credentials:
    """The credentials of one program from the key directory: ``role`` "base", "world",
    "positioning", or the rover ids a rover program drives. InputError naming the file when one is
    missing, malformed or made for another fleet."""
    from .._validate import InputError, read_toml

    d = Path(directory)
    pub_file = d / "fleet.toml"
    if not pub_file.is_file():
        raise InputError(f"{d}: no fleet.toml (make the fleet's keys with `roverbed keys init {d}`)")
    table, _ = read_toml(pub_file, "fleet key file")
    where = str(pub_file)
    pub = table.get("base_public")
    if not (isinstance(pub, str) and len(pub) == 64 and _is_hex(pub)):
        raise InputError(f"{where}.base_public: expected 64 hex digits")
    if table.get("fleet") != fleet:
        raise InputError(f"{where}: keys of the fleet {table.get('fleet')!r}, not of {fleet!r} (--fleet)")
    creds = Credentials(fleet, bytes.fromhex(pub))
    if isinstance(role, str):
        if role not in HUBS:
            raise ValueError(f"`role` must be one of {', '.join(HUBS)} or rover ids, got {role!r}")
        t = _read_key(d / f"{role}.key", role)
        need = {"base": ("signing",), "world": ("base",)}.get(role, ())
        for k in ("secret", *need):
            if k not in t:
                raise InputError(f"{d / (role + '.key')}: missing field '{k}'")
        creds.hubs[role] = bytes.fromhex(t["secret"])
        if role == "base":
            creds.signing = bytes.fromhex(t["signing"])
        if role == "world":
            creds.links[("base", "world")] = bytes.fromhex(t["base"])
    else:
        for r in role:
            p = _rover_file(d, int(r))
            t = _read_key(p, "rover")
            if t.get("rover") != int(r):
                raise InputError(f"{p}: the key file of rover {t.get('rover')!r}, not of rover {int(r)}")
            missing = [h for h in HUBS if h not in t]
            if missing:
                raise InputError(f"{p}: missing field '{missing[0]}'")
            for h in HUBS:
                creds.links[(h, f"rover:{int(r)}")] = bytes.fromhex(t[h])
    return creds


def fingerprint(public: bytes) -> str:
    """A short name of a public key, to compare by eye."""
    return hashlib.sha256(public).hexdigest()[:16]
