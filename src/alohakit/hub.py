"""Hugging Face Hub repositories as local folders, for ``--from-hub REPO_ID``: a LeRobot
dataset for ``alohakit train`` and ``alohakit convert``, a LeRobot ACT checkpoint for
``alohakit import-lerobot``.

``huggingface_hub.snapshot_download`` fetches the repository once into the hub's cache
(``HF_HUB_CACHE``, default ``~/.cache/huggingface/hub``) and returns the snapshot folder;
later calls, and every call with ``HF_HUB_OFFLINE=1``, read the cache without the network.
The commands then read the folder exactly as a local one.
"""

from __future__ import annotations

from pathlib import Path

#: --from-hub's kinds of repository: what the command reads -> the hub's repo_type.
REPO_TYPES = {"dataset": "dataset", "checkpoint": "model"}


def parse_repo(text: str) -> tuple[str, str | None]:
    """``"org/name"`` or ``"org/name@revision"`` -> (repo id, revision or None)."""
    repo_id, _, revision = text.partition("@")
    if repo_id.count("/") != 1 or not all(repo_id.split("/")):
        raise ValueError(f"--from-hub takes ORG/NAME or ORG/NAME@REVISION, got {text!r}")
    return repo_id, (revision or None)


def snapshot(text: str, kind: str) -> Path:
    """The local folder of hub repository ``text`` (``ORG/NAME[@REVISION]``), downloaded
    into the hub's cache if it is not there yet.

    Args:
        text: the repository, optionally with a revision (branch, tag or commit).
        kind: "dataset" or "checkpoint" (a model repository on the hub).

    Raises:
        ValueError: a malformed id, or a repository or revision the hub does not have.
        ConnectionError: not in the cache and the hub cannot be reached (no network, or
            ``HF_HUB_OFFLINE=1``).
    """
    repo_id, revision = parse_repo(text)
    repo_type = REPO_TYPES[kind]
    from huggingface_hub import constants, errors, snapshot_download

    where = f"--from-hub {text} ({repo_type} repository)"
    try:
        return Path(snapshot_download(repo_id, repo_type=repo_type, revision=revision))
    except (errors.RepositoryNotFoundError, errors.RevisionNotFoundError, errors.HFValidationError) as exc:
        raise ValueError(f"{where}: {_one_line(exc)}") from None
    except (errors.LocalEntryNotFoundError, errors.HfHubHTTPError,
            getattr(errors, "IncompleteSnapshotError", errors.LocalEntryNotFoundError)) as exc:  # (2.x only)
        offline = " (HF_HUB_OFFLINE is set)" if constants.HF_HUB_OFFLINE else ""
        raise ConnectionError(f"{where}: not in the hub cache {constants.HF_HUB_CACHE} and the hub cannot be "
                              f"reached{offline}; download it where there is a network, or copy that cache "
                              f"here: {_one_line(exc)}") from None


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


__all__ = ["REPO_TYPES", "parse_repo", "snapshot"]
