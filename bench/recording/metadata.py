"""What every bench recording carries besides its frames: metadata records, attachments, a file name.

Shared by every run mode (``bench sim``, ``bench run`` realtime / lockstep / attached); the judge reads
the same attachments back (:data:`PROFILE_ATTACHMENT`, :data:`DBC_ATTACHMENT`).
"""

from __future__ import annotations

import datetime
from pathlib import Path

import yaml

from bench import __version__
from bench.profiles import Profile, profile_to_dict
from bench.protocol import Codec

PROFILE_ATTACHMENT = "profile.yaml"
DBC_ATTACHMENT = "sea_bench.dbc"


def recording_metadata(profile: Profile, codec: Codec, *, mode: str, transport: str) -> tuple[dict, dict]:
    """Metadata records and attachments every bench recording carries.

    Returns ``(metadata, attachments)``: metadata maps a record name to a string dict (run, profile,
    versions); attachments map a name to ``(media type, bytes)`` (the resolved profile and the DBC).
    """
    import cantools
    import mcap
    import numpy

    profile_yaml = yaml.safe_dump(profile_to_dict(profile), sort_keys=False).encode()
    meta = {
        "run": {"mode": mode, "transport": transport, "profile": profile.name,
                "protocol_version": str(codec.protocol_version)},
        "profile": {"name": profile.name, "source": str(profile.source), "yaml": profile_yaml.decode()},
        "versions": {"sea_bench": __version__, "cantools": cantools.__version__,
                     "mcap": getattr(mcap, "__version__", "?"), "numpy": numpy.__version__},
    }
    attachments = {
        PROFILE_ATTACHMENT: ("application/yaml", profile_yaml),
        DBC_ATTACHMENT: ("text/plain", codec.dbc_text.encode()),
    }
    return meta, attachments


def default_output(profile: Profile, mode: str, directory: str | Path = "runs") -> Path:
    """``runs/<profile>-<mode>-<UTC time>.mcap`` (the directory is created)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    return d / f"{profile.name}-{mode}-{stamp}.mcap"
