"""Check a whole bag (metadata.yaml and its MCAP files): the findings of ``walkassist bag check``."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from walkassist_ros.bag.errors import ReaderError
from walkassist_ros.bag.metadata import parse_metadata
from walkassist_ros.bag.scan import FileScan, Problem, scan_file

__all__ = ['BagCheck', 'check_bag', 'metadata_problems']


@dataclass
class BagCheck:
    """What :func:`check_bag` found: each file's scan and the problems of metadata.yaml."""

    path: Path
    scans: list[FileScan] = field(default_factory=list)
    metadata_problems: list[Problem] = field(default_factory=list)

    @property
    def healthy(self) -> bool:
        """No problem in any file or in metadata.yaml."""
        return not self.metadata_problems and all(s.healthy for s in self.scans)

    def problems(self) -> list[str]:
        """Every problem as a line naming its file."""
        lines = [f'{s.path}: {p}' for s in self.scans for p in s.problems]
        lines += [str(p) for p in self.metadata_problems]
        return lines

    def format(self) -> str:
        """The problems (one a line), then a closing line."""
        messages = sum(len(s.messages) for s in self.scans)
        chunks = sum(len(s.chunks) for s in self.scans)
        topics = {ch.topic for s in self.scans for ch in s.channels.values()}
        what = (f'{len(self.scans)} file{"s" if len(self.scans) != 1 else ""}, {chunks} chunks, {messages} messages '
                f'on {len(topics)} topics')
        if self.healthy:
            return f'{self.path}: healthy ({what}; every chunk, CRC, size and index checked)'
        problems = self.problems()
        lost = sum(1 for s in self.scans for c in s.chunks if not c.intact)
        tail = (f'{self.path}: damaged: {len(problems)} problem{"s" if len(problems) != 1 else ""}'
                + (f', {lost} damaged or unreadable chunk{"s" if lost != 1 else ""}' if lost else '')
                + f' ({what} readable); `walkassist bag recover {self.path}` keeps every intact chunk')
        return '\n'.join([*problems, tail])


def _bag_files(path: Path) -> tuple[Path, list[Path], Path | None]:
    """(bag directory, its MCAP files, its metadata.yaml or None)."""
    if not path.exists():
        msg = f'{path}: no such bag (the path does not exist)'
        raise ReaderError(msg)
    if path.is_file():
        if path.name == 'metadata.yaml':
            return _bag_files(path.parent)
        if path.suffix != '.mcap':
            msg = f'{path}: not a bag (expected a bag directory or an .mcap file)'
            raise ReaderError(msg)
        return path.parent, [path], None
    meta = path / 'metadata.yaml'
    mcaps = sorted(path.glob('*.mcap'))
    if not mcaps and not meta.is_file():
        msg = f'{path}: not a bag (no metadata.yaml and no .mcap file)'
        raise ReaderError(msg)
    return path, mcaps, meta if meta.is_file() else None


def check_bag(path: str | os.PathLike[str]) -> BagCheck:
    """Read every chunk and message of the bag at ``path``, check CRCs, sizes, indexes and metadata.yaml."""
    bag, mcaps, meta_file = _bag_files(Path(path))
    out = BagCheck(Path(path))
    meta = None
    files = mcaps
    if meta_file is not None:
        try:
            meta = parse_metadata(meta_file.read_text(encoding='utf-8'), str(meta_file))
        except (OSError, UnicodeDecodeError) as err:
            out.metadata_problems.append(Problem(-1, f'{meta_file}: unreadable ({type(err).__name__}: {err})'))
        except ReaderError as err:
            out.metadata_problems.append(Problem(-1, str(err)))
        if meta is not None:
            if meta.storage_identifier != 'mcap':
                msg = f'{bag}: storage {meta.storage_identifier!r}: bag check reads MCAP bags only'
                raise ReaderError(msg)
            files = [bag / rel for rel in meta.relative_file_paths]
            for f in files:
                if not f.is_file():
                    out.metadata_problems.append(Problem(-1, f'{meta_file}: names {f.name}, which is missing'))
            files = [f for f in files if f.is_file()]
            for extra in mcaps:
                if extra not in files:
                    out.metadata_problems.append(Problem(-1, f'{meta_file}: does not name {extra.name}'))
    elif Path(path).is_dir():
        out.metadata_problems.append(Problem(-1, f'{bag / "metadata.yaml"}: missing'))
    out.scans = [scan_file(f) for f in files]
    for scan in out.scans:
        if scan.size < 8 or (scan.problems and scan.problems[0].offset == 0 and 'bad magic' in scan.problems[0].what):
            what = scan.problems[0].what if scan.problems else 'not an MCAP file'
            msg = f'{scan.path}: {what}'
            raise ReaderError(msg)
    if meta is not None and meta_file is not None:
        if any(s.unfinished or any(not c.intact for c in s.chunks) for s in out.scans):
            readable = sum(len(s.messages) for s in out.scans)
            if readable != meta.message_count:
                out.metadata_problems.append(Problem(-1, f'{meta_file}: lists {meta.message_count} messages, '
                                                     f'{readable} are readable'))
        else:
            out.metadata_problems.extend(metadata_problems(meta, meta_file, out.scans))
    return out


def metadata_problems(meta: object, meta_file: Path, scans: list[FileScan]) -> list[Problem]:
    """Where parsed metadata.yaml (a BagMetadata) disagrees with the scanned MCAP files of its bag."""
    out: list[Problem] = []
    counts: dict[str, int] = {}
    times: list[int] = []
    for s in scans:
        for cid, n in s.channel_counts().items():
            name = s.channels[cid].topic if cid in s.channels else f'channel {cid}'
            counts[name] = counts.get(name, 0) + n
        if s.messages:
            times += [min(m[2] for m in s.messages), max(m[2] for m in s.messages)]
    total = sum(len(s.messages) for s in scans)
    message_count = getattr(meta, 'message_count', 0)
    if message_count != total:
        out.append(Problem(-1, f'{meta_file}: message_count {message_count}, the files hold {total}'))
    listed = {t.name: t.message_count for t in getattr(meta, 'topics', [])}
    for name in sorted(set(listed) | set(counts)):
        if listed.get(name, 0) != counts.get(name, 0):
            out.append(Problem(-1, f'{meta_file}: topic {name} has message_count {listed.get(name, 0)}, the files '
                               f'hold {counts.get(name, 0)}'))
    start, duration = getattr(meta, 'starting_time_ns', 0), getattr(meta, 'duration_ns', 0)
    if times and (start, duration) != (min(times), max(times) - min(times)):
        out.append(Problem(-1, f'{meta_file}: starting_time {start} ns and duration {duration} ns, the messages '
                           f'span {min(times)} .. {max(times)} ns'))
    return out
