"""Settings of estimation, grouped by the stage they steer (docs/method.md has the why and
docs/benchmarks.md the measurements behind each default)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

# VerifyConfig.min_score's default: above the evidence (scoring.presence) of every photo
# without any object among the renders of benchmarks/not_found.py (at most 0.12), below that
# of every right pose, rendered (0.74 and more) or real (0.22 and more; docs/method.md).
MIN_SCORE = 0.15


@dataclass(frozen=True)
class MatchConfig:
    """Keypoints of the photo, matching to the repository, RANSAC + PnP."""

    keypoints: int = 200  # top-scoring cells of the photo
    min_score: float = 0.5  # ...among those the KPN calls keypoints (probability >= 0.5)
    ratio: float = 1.0  # 3D-aware ratio test of matching; 1 switches it off
    vote_views: int = 2  # match only to the keypoints of the most voted repository views
    threshold_cells: float = 2.0  # RANSAC reprojection threshold, in cells of the crop
    iterations: int = 2000
    min_inliers: int = 6
    pnp_candidates: int = 5  # objects of a catalogue, best matching first, that get a PnP
    refine: bool = True
    # USAC's inner local optimisation: four fifths of the PnPs' time, and off it changes no
    # dev-set or demo result beyond the spread (docs/benchmarks.md).
    local_optimisation: bool = False
    # Besides the PnP on the voted views' matches, one PnP on each of this many most voted
    # views alone (for the pnp_candidates only): 8 scored LM-O's detections and the demo's
    # views as 4 do, with the edge templates and searches after them (docs/benchmarks.md).
    view_hypotheses: int = 4
    # RANSAC iterations of each view hypothesis: where a view's matches hold no consensus
    # (another object, a wrong view) USAC runs them all, so fewer keep the PnPs cheap.
    hypothesis_iterations: int = 300


@dataclass(frozen=True)
class VerifyConfig:
    """The choice among pose hypotheses by how well each fits the photo: the model's
    silhouette against the keypoint map, times the descriptors' agreement."""

    enabled: bool = True  # False: the most inliers win
    # Fits use the outline mesh decimated (pipeline.meshes.decimate) to at most this many
    # faces: a silhouette on the 16 x 16 grid needs no more, and a search fits a pose some
    # 500 times.
    fit_faces: int = 2000
    # The best pose's evidence (scoring.presence) below which the object counts as not found
    # (ok false): calibrated on renders with and without the object (benchmarks/not_found.py,
    # docs/method.md).
    min_score: float = MIN_SCORE


@dataclass(frozen=True)
class SearchConfig:
    """The search for the best-fitting pose (beyond the paper): the repository views'
    rotations placed on the keypoint map join the PnP hypotheses, and the `candidates` best
    are refined by a local search of the fit, `evaluations` fits each. Needs verify; 0
    candidates switches the search (placements, edges and templates included) off."""

    candidates: int = 3
    # 50 scored the LM-O development set as 150 did, in a third of the fits; 30 as 50 did
    # with the edge search after it, whose starts the time spared pays for (20 lost a view
    # of the demo's 108; docs/method.md).
    evaluations: int = 30
    # Threads that share the searches from several starts (each start's search is
    # independent, its scores compiled and lock-free, so the result does not depend on
    # it); 0: torch's thread count, which `--workers` sets to the cores per worker.
    threads: int = 0


@dataclass(frozen=True)
class EdgeConfig:
    """The edge search on a colour photo (beyond the paper, geometry.edges): the `candidates`
    best distinct candidates, aligned by `icp` iterations of edge ICP, are searched again for
    the edges' score x fit ** fit_power x region agreement ** RegionConfig.power:
    `evaluations` scores each with the broad tolerance (the `starts` best aligned, those within
    `start_share` of the best), then the `keep` best (within `refine_share` of the best)
    `refine_evaluations` more with the sharp one. 0 candidates switches it off."""

    # 3 scored the LM-O development set as 6 did (with the edge templates' 8 starts beside
    # them), in half the edge searches (docs/benchmarks.md).
    candidates: int = 3
    evaluations: int = 20
    # Of the aligned starts (candidates and templates, up to 15), only this many best by
    # the (shaded) broad score get the broad search (0: all): with 8 templates, 6 scored
    # the LM-O development set as all 11 did; with 12 templates, 8 (docs/benchmarks.md).
    starts: int = 8
    # Of those, only the starts whose broad score is at least this share of the best one's
    # get the broad search, and of the `keep` best searched only those within refine_share
    # of the best get the sharp one (0: all): a start or result further behind hardly ever
    # overtakes the best in a search of a few dozen scores. From a record of every start
    # searched and refined, 0.8 and 0.85 changed 1 of 166 LM-O development poses (one more
    # right) and 2 of the demo's 108 views, and spared a seventh of the edge searches' time
    # on LM-O, a quarter on the demo (docs/benchmarks.md).
    start_share: float = 0.8
    keep: int = 3
    refine_share: float = 0.85
    # With the region in the score, 40 left it unconverged; 60 scored the LM-O development
    # set instance for instance as 80 did, and the demo's views 96 of 108 against 97.
    refine_evaluations: int = 60
    # The winner is then moved along its ray to where the sharp score peaks within
    # +- depth_span of its depth, depth_steps a side (0: not): the pattern search's depth
    # moves stop at the first peak (docs/method.md, "Shading and depth").
    depth_span: float = 0.08
    depth_steps: int = 8
    # Tolerance of the broad and sharp stages, px of the 256 px crop: a real photo's object
    # of 40-100 px is upsampled 2-3 times, and its annotation, its scan and its edges agree
    # to a pixel or two of the photo (4 / 2 px lost a tenth of LM-O's poses).
    tau_px: tuple[float, float] = (8.0, 4.0)
    # Edges come from the outline mesh coarsened to at most this many faces (their
    # visibility from the fit_faces one): a 30k-face scan costs 25 ms a score, 5k about 4.
    faces: int = 5000
    crease_deg: float = 45.0  # a mesh edge between faces this far apart counts as a crease
    icp: int = 8
    # The fit's keypoint map and descriptors are coarse on thin objects and mislead where
    # the network is weakly trained: they weigh less than the edges.
    fit_power: float = 0.25
    # "evidence" (geometry.edges.edge_evidence): the log-likelihood ratio of the photo's
    # edges at the model's against chance, over the box's perimeter, through a logistic;
    # "mean": the mean agreement over the visible edge points, which favours poses that hide
    # faint creases. `show` is the share of contour and of crease points assumed to show.
    score: str = "evidence"
    show: tuple[float, float] = (0.9, 0.5)
    canny: tuple[float, float] = (15.0, 45.0)  # low enough for faint creases


@dataclass(frozen=True)
class RegionConfig:
    """The region agreement of the model's silhouette with the photo's colours
    (geometry.region): edges weigh the outline's shape, the region whether object or
    background lies inside it."""

    power: float = 2.0  # the edge search's score is times region ** power; 0 switches it off
    band_px: int = 3  # the rim it compares, at the fits' resolution (128 px for 256)
    rank_starts: bool = True  # the edge search's starts chosen by fit x region ** power
    # The edge templates' best matches ranked by their score x region ** power before the
    # distinct ones are kept: the templates' edges alone rank a half-turned thin tool alike.
    rank_templates: bool = True


@dataclass(frozen=True)
class ShadingConfig:
    """The shading agreement of a pose (geometry.shading): R^2 of the crop's colours fitted
    by the model's normals there (their spherical harmonics up to `order`), on the
    detector's mask (no mask: not used). The edge search ranks its aligned starts, its
    searched poses and its results by their score x max(floor, agreement) ** power; 0
    switches it off."""

    # 1 turned more rotations right but chose worse depths (docs/method.md).
    power: float = 0.5
    floor: float = 0.05
    erode_px: int = 2  # px (of `side`) inside the mask's rim
    side: int = 128  # the crop reduced to this side: the shading varies slowly
    # The shading picks among the results' rotations, not their depth: the best shaded
    # result within this many degrees of the edges' best yields to the latter
    # (search.basin_winner).
    basin_deg: float = 20.0
    # The spherical harmonics of the normals the colours are fitted by: 1, a distant light
    # and an ambient term; 2, any distant lighting of a diffuse surface (nearly), which
    # scored 0.006-0.009 more of the BOP mean on LM-O (docs/method.md).
    order: int = 2


@dataclass(frozen=True)
class TemplateConfig:
    """Edge templates (beyond the paper, geometry.edge_templates): the model's edges from
    `views` directions over the sphere at `rolls` turns each, fitted to the object's box and
    scored on the photo's edges; the `candidates` best join the edge search's starts. They
    need a box; 0 candidates switches them off."""

    # 12 scored LM-O's detections 0.02 higher than 8 (with EdgeConfig.starts 8): with the
    # shading in the ranking, a start in the true pose's basin now mostly wins, and the
    # searches from the wrong ones seldom cross into it (docs/method.md).
    candidates: int = 12
    views: int = 400
    rolls: int = 72
    points: int = 96


@dataclass(frozen=True)
class LocateConfig:
    """A colour photo without a box: the keypoint map of the whole photo gives a coarse box
    that GrabCut, started from it grown by `grow`, tightens (pipeline.estimate.locate)."""

    enabled: bool = True
    grow: float = 1.2
    grabcut_iterations: int = 4


@dataclass(frozen=True)
class MaskConfig:
    """A detector's mask of the object, where one is given (Estimator.estimate's `mask`): the
    map that the fits and placements compare the model's silhouette against becomes the
    larger of `weight` x the mask's share of each cell and the network's keypoint map
    (`combine` "max"; "blend": weight x mask + (1 - weight) x map), and with
    `keypoints_inside` only the photo's keypoints on the mask (grown by one cell) are
    matched. Measured on LM-O's default detections (docs/benchmarks.md): the mask alone as
    the map (blend, weight 1) lost 0.01 of the BOP mean to the boxes alone and pushed the
    depth out (a visible mask is smaller than the occluded object's silhouette); the
    larger of the two gained 0.01 and 0.03 Acc_pi/6; the keypoints on the mask alone
    changed nothing beyond the spread."""

    weight: float = 1.0  # 0 ignores the mask
    keypoints_inside: bool = False
    combine: str = "max"


@dataclass(frozen=True)
class CatalogueConfig:
    """Catalogues of index_from objects or more: an inner-product index over all their
    descriptors shortlists the `shortlist` objects most like the photo, and only those are
    matched (pipeline.estimate.shortlist); smaller ones match every object. 0: never. Of
    any catalogue, the pose search runs only for the objects that the cheap stages leave
    in doubt (search_doubt)."""

    index_from: int = 100
    shortlist: int = 10  # at least matching.pnp_candidates
    neighbours: int = 8  # catalogue descriptors found per photo keypoint
    dims: int = 128  # the index's projection of the descriptors
    nprobe: int = 8  # inverted lists searched (FAISS), of about sqrt(descriptors)
    # Of the matching.pnp_candidates objects, solved first without the pose search, only
    # those whose fit is at least this share of the best one's are searched (0: all).
    search_doubt: float = 0.8


@dataclass(frozen=True)
class EstimateConfig:
    size: int = 256  # network input side: 16 x 16 = 256 cells, at least the 200 keypoints
    margin: float = 2.0  # crop side = margin x the box's longer side
    matching: MatchConfig = field(default_factory=MatchConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    edges: EdgeConfig = field(default_factory=EdgeConfig)
    region: RegionConfig = field(default_factory=RegionConfig)
    shading: ShadingConfig = field(default_factory=ShadingConfig)
    templates: TemplateConfig = field(default_factory=TemplateConfig)
    locate: LocateConfig = field(default_factory=LocateConfig)
    catalogue: CatalogueConfig = field(default_factory=CatalogueConfig)
    mask: MaskConfig = field(default_factory=MaskConfig)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1)

    def replace(self, **changes) -> EstimateConfig:
        """A copy with fields changed, nested ones by `group__field` names:
        `config.replace(size=128, edges__candidates=0)`."""
        groups: dict[str, dict] = {}
        top = {}
        for name, value in changes.items():
            group, _, key = name.partition("__")
            if key:
                groups.setdefault(group, {})[key] = value
            else:
                top[name] = value
        for group, fields in groups.items():
            top[group] = dataclasses.replace(getattr(self, group), **fields)
        return dataclasses.replace(self, **top)
