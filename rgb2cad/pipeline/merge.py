"""`rgb2cad merge`: what share jobs (`--shard I/N`) wrote, as one job writes it: render
caches (pipeline.render.merge) or descriptor repositories (cache.repository)."""

from __future__ import annotations

from pathlib import Path


def merge_outputs(out: Path, sources: list[Path]) -> str:
    """Merge the caches or repositories `sources` into `out` (a cache alone: its shares'
    indexes); returns the line that tells what was merged. ValueError where the sources mix
    kinds or do not merge (other settings, another model), OSError as the writers raise."""
    out, sources = Path(out), [Path(s) for s in sources]
    repositories = [s for s in sources if s.is_file()]
    if repositories or out.suffix == ".h5":
        from rgb2cad.cache.repository import merge_repositories
        from rgb2cad.pipeline.export import index_catalogue

        if len(repositories) != len(sources) or not sources:
            raise ValueError("merge OUT.h5 REPO.h5...: give repository files only")
        ids = merge_repositories(out, sources)
        index_catalogue(out)
        return f"{len(ids)} objects; repository: {out}"
    from rgb2cad.pipeline.render.merge import merge_caches

    summary = merge_caches(out, sources)
    missing = (f"; shares without an index: {', '.join(summary.missing_shares)}"
               if summary.missing_shares else "")
    return (f"{summary.objects} objects ({summary.copied} shards copied, "
            f"{len(summary.failed)} failed in their renders{missing}); cache: {out}")
