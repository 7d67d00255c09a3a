"""GraphGrasp (the GraphGrasp paper, Sec. 3.3-3.6) in torch; training only.

Input: ``points`` (B, N, 3) in metres (and, with ``use_normals``, unit ``normals``
(B, N, 3)), multiplied by ``input_scale`` (to decimetres) before any layer sees
them; every output is per input point, per object-graph node or per grasp-graph
node, and names the point indices it belongs to.

Scene graph (Sec. 3.3), ``SceneGraph``:
    kNN graph          ``knn``: the k nearest other points (k = ``neighbors``, the
                       paper's 32), squared distances block by block then
                       ``torch.topk``, which export to ONNX as MatMul + TopK.
    adjacency          A_ij = 1 if j is one of i's k nearest (d_ij <= r_i, the k-th
                       distance); a kNN graph is not symmetric, so S = I + (A + A^T)/2
                       (mutual neighbours weigh 1, one-sided ones 1/2) and
                       Â = D^-1/2 S D^-1/2, D = diag(sum_j S_ij): the symmetric
                       normalisation of A + I (the paper prints D^-1/2 A D^1/2; with
                       D^+1/2 it would not be symmetric).
    F                  per point: max over the k neighbours of MLP([p_j - p_i, n_j])
                       (``LocalEncoder``): PointNet++'s set abstraction with every
                       point a centroid and the kNN group as its ball, since the
                       graph needs a feature on each of the N nodes.
    F_h = λ_h(Â^h F)   h = 1..``hops``, λ_h one linear map per hop, d -> d_h.
    B_loc              softmax(A(F_h) + M(F_h)): A, M = mean and max over the hop
                       axis (the only pooling that leaves B_loc in R^{N x d_h}, as the
                       paper sizes it); softmax over the d_h channels, times d_h.
    F_loc = B_loc ⊗ F̄  Eq. 1, F̄ = A(F_h) the hop-averaged multi-hop feature.
    F_gl = MLP(A(F̄))  Eq. 2, A = mean over the N points: (B, d_h).
    𝓕_gl = F̄ + N(F̄ F_gl^T) F_gl
                       Eq. 3, N = cosine normalisation: each point's dot product
                       with F_gl over both norms, so the enhancement is bounded.
    F_e = MLP(P)       the position embedding.
    F_scene            EdgeConv (DGCNN) over the same kNN graph on [F_loc, 𝓕_gl, F_e]:
                       max_j MLP([x_i, x_j - x_i]).

Object graph (Sec. 3.4), ``ObjectGraph``, on F_scene (N x D):
    q (N, H, d) L2-normalised per head, k (N, d) softmax over the N points, v (N, d)
    L2-normalised; d = D_q / H = D_k = D_v (``head_dim``).
    α = einsum(k, v) (d x d); F_α = einsum(q, α) (N, H, d): the efficient-attention form.
    G = einsum(v, A_rand) (N, d, d), A_rand ∈ {0, 1}^{d x d x d} / (p d), p =
    ``random_edge_probability``; A_rand is a fixed buffer drawn once from a
    ``torch.Generator`` seeded with ``random_adjacency_seed`` (saved in the state
    dict too), so every build of one config and its ONNX export see the same graph.
    Self-loop: v reshaped to (N, d, d) by broadcasting each v_n over the rows, plus I,
    added to G; F_G = einsum(q, G) (N, H, d).
    F_obj = MLP(F_α + F_G) + F_scene; a per-point MLP (the paper's 1x1 conv) gives
    one object-vs-background logit per point.
    A_rand connects feature channels, not points, so it does not break the
    network's equivariance to a permutation of the points.

Grasp graph (Sec. 3.5), ``GraspGraph``: the ``object_nodes`` points with the
highest object logits are the object graph's nodes (the paper keeps 7,000 of
15,000); a kNN graph over them and its Â as above; three graph convolutions
X <- ReLU(Â X W); per node a grasp score S in [0, 1] (sigmoid) and a hop level
S_h in [0, H_S] (H_S * sigmoid, H_S = ``max_hop_level``, the paper's up to 10);
the ``grasp_nodes`` nodes of highest S are the grasp graph (Eq. 4: V_grasp =
Top(Conv(F_graph(F_obj)))).

Grasp pose (Sec. 3.6, GraspNet's parameterisation), ``PoseHeads``, per grasp node:
approach-view logits over ``num_views`` views (``approach_views``: GraspNet's
Fibonacci lattice), in-plane angle logits over ``num_angles`` bins of [0, π),
depth logits over the ``depths`` bins and the opening width, min_width +
(max_width - min_width) sigmoid(·), the gripper preset's range.

Memory at the paper's N = 15,000 (float32, per scene): a dense N x N matrix is
900 MB, and its powers Â^h are dense too (kNN graphs fill in after a few hops),
so ``GraphAdjacency`` keeps the graph as each point's 2k nearest with their weights
in S and applies Â by one gather (A^T's edges found by comparing d_ij with r_j, so
no scatter-add, which onnxruntime runs slowly): Â^h F is h such products, O(N 2k d)
each (at d = 64: 246 MB for the gathered (N, 2k, d) block), and Â^h itself is never
formed. ``knn`` computes
distances ``knn_chunk`` rows at a time (1,024 x 15,000 x 4 B = 61 MB a block).
``dense_adjacency`` (the N x N form) is kept as the reference the tests compare with.

Ablations (Table 3): ``local_global = False`` drops Sec. 3.3's multi-hop features and
Eq. 1-3 (F_scene = EdgeConv([λ(F), F_e])), ``graph_transformer = False`` Sec. 3.4's attention
and random-adjacency branch (F_obj = MLP(F_scene) + F_scene); the third row, without the
multi-metric labels, is a training choice (``loss.SCORE_LABELS``).

Parameters: the paper reports 3.2 M (``PAPER_PARAMETERS``); ours are
``parameter_count(GraphGrasp())`` = 239,872 at the default (CPU) config and 913,600
at ``paper_scale_config()`` (the paper does not give its widths: those are our
guess; the gap to 3.2 M says only that the paper's layers are wider or more than that guess).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from models.socn.network import mlp  # Linear + ReLU layers, channels last, as every model here
from service.core.gripper import BAXTER_ELECTRIC, gripper_preset

PAPER_PARAMETERS = 3_200_000  # Sec. 4.3, Table 2: GraphGrasp's size as the paper reports it


@dataclass(frozen=True)
class GraphGraspConfig:
    """Architecture, sized for training on one CPU thread; the paper's values are noted."""

    # Sized for a plan on two CPU cores (the paper: a GPU): the cost grows with N and k (the kNN
    # distance blocks and the gathers over each point's 2k nearest); the card times this N and the paper's.
    num_points: int = 1024  # N, the input cloud (the paper: 15,000)
    # Network units per metre: coordinates enter the MLPs in decimetres, so a table-top
    # scene spans a few units. In metres the centimetre steps that tell a box from the
    # table are too small for these unnormalised layers (measured on the tests' box
    # scenes, 40 Adam steps: L_mask 0.69 -> 0.69 in metres, 0.69 -> 0.07 in decimetres).
    input_scale: float = 10.0
    use_normals: bool = False  # a second input (B, N, 3) of unit normals feeds the local encoder
    neighbors: int = 16  # k of every kNN graph (Sec. 4.2: 32)
    knn_chunk: int = 1024  # query rows per pairwise-distance block: bounds memory at large N
    point_mlp: tuple[int, ...] = (32, 64)  # LocalEncoder widths; the last is d (F's width)
    hops: int = 3  # h = 1..hops of Â^h F
    hop_dim: int = 64  # d_h
    global_mlp: tuple[int, ...] = (64,)  # hidden widths of Eq. 2's MLP (its output is d_h)
    position_mlp: tuple[int, ...] = (32,)  # hidden widths of the position embedding (output d_h)
    edge_mlp: tuple[int, ...] = (128,)  # EdgeConv widths; the last is D (F_scene's width)
    attention_heads: int = 4  # H of Sec. 3.4
    head_dim: int = 32  # d = D_q / H = D_k = D_v
    random_edge_probability: float = 0.5  # edge density of A_rand
    random_adjacency_seed: int = 0  # A_rand's generator seed
    object_mlp: tuple[int, ...] = (128,)  # hidden widths of MLP(F_f) (its output is D)
    object_nodes: int = 512  # object-graph nodes kept (the paper: 7,000 of 15,000)
    gcn_widths: tuple[int, int, int] = (128, 128, 128)  # the three graph convolutions
    head_hidden: int = 64  # hidden width of every per-node head
    max_hop_level: int = 10  # H_S
    grasp_nodes: int = 64  # K of Eq. 4's Top (the paper: 1,024)
    num_views: int = 300  # approach views (GraspNet's 300)
    num_angles: int = 12  # in-plane angle bins over [0, π) (GraspNet's 12)
    depths: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04)  # m, depth bins (GraspNet's 4)
    gripper: str = BAXTER_ELECTRIC.name  # service.core.gripper preset: the width range
    # Table 3's ablation switches (both on in the paper's network and in every shipped one):
    # off, the scene graph is the local encoder, the position embedding and EdgeConv alone
    # (no multi-hop features, no B_loc, no global self-enhancement) ...
    local_global: bool = True
    # ... and the object graph a residual MLP on F_scene without the attention and A_rand.
    graph_transformer: bool = True

    def __post_init__(self) -> None:
        if not self.neighbors < self.object_nodes <= self.num_points:
            raise ValueError(
                f"need neighbors ({self.neighbors}) < object_nodes ({self.object_nodes}) "
                f"<= num_points ({self.num_points})"
            )
        if not 1 <= self.grasp_nodes <= self.object_nodes:
            raise ValueError(f"grasp_nodes ({self.grasp_nodes}) must be in [1, object_nodes={self.object_nodes}]")
        if self.hops < 1 or self.knn_chunk < 1 or self.max_hop_level < 1 or self.input_scale <= 0:
            raise ValueError("hops, knn_chunk and max_hop_level must be >= 1, input_scale > 0")
        if not 0.0 < self.random_edge_probability <= 1.0:
            raise ValueError(f"random_edge_probability must be in (0, 1], got {self.random_edge_probability}")
        if self.num_views < 2 or self.num_angles < 2 or len(self.depths) < 1:
            raise ValueError("num_views >= 2, num_angles >= 2, at least one depth bin")
        gripper_preset(self.gripper)  # an unknown preset fails here, naming the known ones

    @property
    def min_width(self) -> float:
        """m, the gripper's closed opening: the width head's lower bound."""
        return gripper_preset(self.gripper).min_width

    @property
    def max_width(self) -> float:
        """m, the gripper's full opening: the width head's upper bound."""
        return gripper_preset(self.gripper).max_width

    @property
    def scene_dim(self) -> int:
        """D, the width of F_scene and F_obj."""
        return self.edge_mlp[-1]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GraphGraspConfig:
        """Inverse of ``to_dict``; an unknown key is an error."""
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown GraphGraspConfig fields: {sorted(unknown)}")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)


def paper_scale_config() -> GraphGraspConfig:
    """The paper's sizes where it states them (N = 15,000, k = 32, 7,000 object nodes,
    1,024 grasp nodes, 300 views); the widths, which it does not state, are our guess."""
    return replace(
        GraphGraspConfig(),
        num_points=15000,
        object_nodes=7000,
        grasp_nodes=1024,
        point_mlp=(64, 128),
        hop_dim=128,
        global_mlp=(128,),
        position_mlp=(64,),
        edge_mlp=(256,),
        head_dim=64,
        object_mlp=(256,),
        gcn_widths=(256, 256, 256),
        head_hidden=128,
    )


def approach_views(num_views: int) -> np.ndarray:
    """(V, 3) unit vectors on GraspNet's Fibonacci lattice (``generate_views``): view i
    is a point on the unit sphere around the grasp point; the gripper approaches along
    -view (towards the point). Class i of the view head is this row."""
    phi = (math.sqrt(5.0) - 1.0) / 2.0
    i = np.arange(num_views, dtype=np.float64)
    z = (2.0 * i + 1.0) / num_views - 1.0
    r = np.sqrt(1.0 - z**2)
    return np.stack([r * np.cos(2.0 * np.pi * i * phi), r * np.sin(2.0 * np.pi * i * phi), z], axis=1)


def knn(points: torch.Tensor, k: int, chunk: int) -> torch.Tensor:
    """(B, N, 3) -> (B, N, k) indices of each point's k nearest other points, nearest first.

    |a|^2 + |b|^2 - 2 a.b per block of ``chunk`` query rows (one MatMul), the point
    itself pushed to +inf so that it is never its own neighbour (the adjacency adds
    the self-loop explicitly). N is fixed for a trace, so the loop unrolls."""
    n = points.shape[1]
    squared = (points * points).sum(-1)  # (B, N)
    columns = torch.arange(n, device=points.device)
    blocks = []
    for start in range(0, n, chunk):
        rows = slice(start, start + chunk)  # the last block is shorter: slicing stops at N
        distances = squared[:, rows, None] + squared[:, None, :] - 2.0 * points[:, rows] @ points.transpose(1, 2)
        is_self = columns[rows, None] == columns[None, :]
        distances = distances.masked_fill(is_self, float("inf"))
        blocks.append(torch.topk(distances, k, dim=-1, largest=False).indices)
    return blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=1)


def gather_neighbors(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), index (B, M, k) into N -> (B, M, k, C): one flat Gather, no
    (B, M, k, C) index tensor (torch.gather would need one)."""
    batch, n, channels = x.shape
    offsets = torch.arange(batch, device=x.device).reshape(-1, 1, 1) * n
    flat = x.reshape(-1, channels)[(index + offsets).reshape(-1)]
    return flat.reshape(batch, index.shape[1], index.shape[2], channels)


def gather_points(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), index (B, M) into N -> (B, M, C)."""
    return gather_neighbors(x, index[:, :, None])[:, :, 0]


@dataclass(frozen=True)
class GraphAdjacency:
    """Â = D^-1/2 S D^-1/2 of the symmetric kNN graph, kept as neighbour lists.

    S_ij = [i = j] + ([d_ij <= r_i] + [d_ij <= r_j]) / 2, r_i the distance to i's k-th nearest
    other point: j among i's k nearest weighs 1/2, i among j's k nearest another 1/2 (mutual
    neighbours 1), D_ii = sum_j S_ij. Row i is kept over its ``K = 2k``
    nearest (``candidates``, ``weight`` = S_ij there), so the in-neighbours (the j with i among
    their k nearest) come from a gather of r_j rather than a scatter-add: onnxruntime's
    ScatterElements with a reduction took 950 of 1,300 ms of a forward pass at N = 2,048 (its
    profiler, the default config, one thread). Exact wherever every point that counts i among
    its k nearest lies among i's K nearest; elsewhere such an edge is dropped on i's side
    (``tests/test_graphgrasp.py`` measures how often on a camera view).

    ``index`` (B, N, k): i's k nearest (the encoders' groups); ``candidates`` and ``weight``
    (B, N, K); ``inv_sqrt_degree`` (B, N, 1): D_ii^-1/2."""

    index: torch.Tensor
    candidates: torch.Tensor
    weight: torch.Tensor
    inv_sqrt_degree: torch.Tensor

    @classmethod
    def from_points(cls, points: torch.Tensor, k: int, chunk: int, candidates: int | None = None) -> GraphAdjacency:
        """``candidates``: K, by default 2k (at most N - 1; the network passes it, from its config,
        so that a trace does not read N off the tensor)."""
        count = candidates if candidates is not None else min(2 * k, points.shape[1] - 1)
        index = knn(points, count, chunk)
        # Recomputed as |p_j - p_i|^2, which is d_ji^2 to the bit (the matrix-product form is not),
        # so that "i is j's k-th nearest" compares a distance with itself, in torch as in onnxruntime.
        squared = ((gather_neighbors(points, index) - points[:, :, None, :]) ** 2).sum(dim=-1)
        radius = torch.topk(squared, k, dim=-1, largest=False).values[:, :, k - 1]  # (B, N): r_i^2
        radius_j = gather_neighbors(radius[:, :, None], index)[..., 0]  # (B, N, K): r_j^2
        weight = 0.5 * ((squared <= radius[:, :, None]).float() + (squared <= radius_j).float())
        degree = 1.0 + weight.sum(dim=-1)
        return cls(index[:, :, :k], index, weight, degree.rsqrt()[:, :, None])

    def propagate(self, x: torch.Tensor) -> torch.Tensor:
        """Â x for x (B, N, C): the self-loop plus the weighted neighbours, one gather."""
        y = x * self.inv_sqrt_degree
        neighbors = (gather_neighbors(y, self.candidates) * self.weight[..., None]).sum(dim=2)
        return (y + neighbors) * self.inv_sqrt_degree


def dense_adjacency(points: torch.Tensor, k: int) -> torch.Tensor:
    """The exact Â of ``GraphAdjacency`` as a dense (B, N, N) matrix, every pair considered:
    the reference the neighbour lists are tested against (fine at small N; 900 MB a scene at
    N = 15,000)."""
    n = points.shape[1]
    squared = (points * points).sum(-1)
    distances = squared[:, :, None] + squared[:, None, :] - 2.0 * points @ points.transpose(1, 2)
    distances = distances.masked_fill(torch.eye(n, dtype=torch.bool, device=points.device), float("inf"))
    radius = torch.topk(distances, k, dim=-1, largest=False).values[:, :, k - 1]
    s = torch.eye(n, device=points.device) + 0.5 * (
        (distances <= radius[:, :, None]).float() + (distances <= radius[:, None, :]).float()
    )
    inv_sqrt = s.sum(-1).rsqrt()
    return inv_sqrt[:, :, None] * s * inv_sqrt[:, None, :]


class LocalEncoder(nn.Module):
    """F: max over each point's kNN group of MLP([p_j - p_i, n_j]) (PointNet++ SA)."""

    def __init__(self, config: GraphGraspConfig) -> None:
        super().__init__()
        self.mlp = mlp(config.point_mlp, 6 if config.use_normals else 3)

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None, index: torch.Tensor) -> torch.Tensor:
        grouped = gather_neighbors(points, index) - points[:, :, None, :]
        if normals is not None:
            grouped = torch.cat([grouped, gather_neighbors(normals, index)], dim=-1)
        return self.mlp(grouped).amax(dim=2)


class EdgeConv(nn.Module):
    """max_j MLP([x_i, x_j - x_i]) over i's kNN (DGCNN). The first layer is applied as
    (W_a - W_b) x_i + W_b x_j, per point then gathered: the same arithmetic, but the
    (N, k, ·) block is one hidden layer wide instead of 2 x the input (at N = 15,000,
    k = 32 and the default widths, 128 against 384: 246 MB instead of 737 MB)."""

    def __init__(self, in_dim: int, widths: tuple[int, ...]) -> None:
        super().__init__()
        self.centre = nn.Linear(in_dim, widths[0])  # W_a - W_b, with the bias
        self.neighbor = nn.Linear(in_dim, widths[0], bias=False)  # W_b
        self.rest = mlp(widths[1:], widths[0]) if len(widths) > 1 else nn.Sequential()

    def forward(self, x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        hidden = self.centre(x)[:, :, None, :] + gather_neighbors(self.neighbor(x), index)
        return self.rest(torch.relu(hidden)).amax(dim=2)


@dataclass
class SceneGraphOutput:
    features: torch.Tensor  # (B, N, D) F_scene
    global_feature: torch.Tensor | None  # (B, d_h) F_gl of Eq. 2; None without the local-global embedding


class SceneGraph(nn.Module):
    """Sec. 3.3: F, the multi-hop features, Eq. 1-3, the position embedding, EdgeConv."""

    def __init__(self, config: GraphGraspConfig) -> None:
        super().__init__()
        self.config = config
        d, d_h = config.point_mlp[-1], config.hop_dim
        self.local = LocalEncoder(config)
        # built in this order so that a seed draws the same initial weights as before the switches
        if config.local_global:
            self.hop_maps = nn.ModuleList(nn.Linear(d, d_h) for _ in range(config.hops))  # λ_h
            self.global_mlp = nn.Sequential(mlp(config.global_mlp, d_h), nn.Linear(config.global_mlp[-1], d_h))
        else:  # the ablation: F mapped to d_h beside the position embedding
            self.local_map = nn.Linear(d, d_h)
        self.position = nn.Sequential(mlp(config.position_mlp, 3), nn.Linear(config.position_mlp[-1], d_h))
        self.edge = EdgeConv((3 if config.local_global else 2) * d_h, config.edge_mlp)

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None, graph: GraphAdjacency) -> SceneGraphOutput:
        features = self.local(points, normals, graph.index)  # F (B, N, d)
        f_position = self.position(points)  # F_e
        if not self.config.local_global:
            scene = self.edge(torch.cat([self.local_map(features), f_position], dim=-1), graph.index)
            return SceneGraphOutput(features=scene, global_feature=None)
        hops = []
        propagated = features
        for hop_map in self.hop_maps:
            propagated = graph.propagate(propagated)  # Â^h F, one more hop each time
            hops.append(hop_map(propagated))  # F_h = λ_h(Â^h F)
        stacked = torch.stack(hops, dim=1)  # (B, hops, N, d_h)
        mean_hop, max_hop = stacked.mean(dim=1), stacked.amax(dim=1)
        # softmax over the d_h channels sums to 1 per point; times d_h, a uniform
        # B_loc leaves the features as they are instead of shrinking them d_h-fold.
        b_loc = torch.softmax(mean_hop + max_hop, dim=-1) * self.config.hop_dim
        f_loc = b_loc * mean_hop  # Eq. 1
        f_global = self.global_mlp(mean_hop.mean(dim=1))  # Eq. 2: (B, d_h)
        similarity = F.cosine_similarity(mean_hop, f_global[:, None, :], dim=-1, eps=1e-6)  # N(F̄ F_gl^T)
        f_enhanced = mean_hop + similarity[:, :, None] * f_global[:, None, :]  # Eq. 3
        scene = self.edge(torch.cat([f_loc, f_enhanced, f_position], dim=-1), graph.index)
        return SceneGraphOutput(features=scene, global_feature=f_global)


@dataclass
class ObjectGraphOutput:
    features: torch.Tensor  # (B, N, D) F_obj
    object_logits: torch.Tensor  # (B, N) object (> 0) vs background
    attention_map: torch.Tensor | None  # (B, d, d) α = einsum(k, v); None without the graph transformer


class ObjectGraph(nn.Module):
    """Sec. 3.4: the graph-transformer module and the binary object head."""

    random_adjacency: torch.Tensor  # (d, d, d) A_rand, a buffer
    identity: torch.Tensor  # (d, d) the self-loop's I

    def __init__(self, config: GraphGraspConfig) -> None:
        super().__init__()
        self.config = config
        dim, heads, d = config.scene_dim, config.attention_heads, config.head_dim
        if not config.graph_transformer:  # the ablation: MLP(F_scene) + F_scene
            self.mlp = nn.Sequential(mlp(config.object_mlp, dim), nn.Linear(config.object_mlp[-1], dim))
            self.head = nn.Sequential(mlp((config.head_hidden,), dim), nn.Linear(config.head_hidden, 1))
            return
        self.query = nn.Linear(dim, heads * d)
        self.key = nn.Linear(dim, d)
        self.value = nn.Linear(dim, d)
        generator = torch.Generator().manual_seed(config.random_adjacency_seed)
        edges = torch.rand(d, d, d, generator=generator) < config.random_edge_probability
        # divided by the expected edge count of a row, so G stays on v's scale
        self.register_buffer("random_adjacency", edges.float() / (config.random_edge_probability * d))
        self.register_buffer("identity", torch.eye(d), persistent=False)
        self.mlp = nn.Sequential(mlp(config.object_mlp, heads * d), nn.Linear(config.object_mlp[-1], dim))
        self.head = nn.Sequential(mlp((config.head_hidden,), dim), nn.Linear(config.head_hidden, 1))

    def forward(self, scene: torch.Tensor) -> ObjectGraphOutput:
        if not self.config.graph_transformer:
            features = self.mlp(scene) + scene
            return ObjectGraphOutput(features=features, object_logits=self.head(features)[..., 0], attention_map=None)
        batch, n, _ = scene.shape
        heads, d = self.config.attention_heads, self.config.head_dim
        q = F.normalize(self.query(scene).reshape(batch, n, heads, d), dim=-1)
        k = torch.softmax(self.key(scene), dim=1)  # over the points: α is a weighted mean
        v = F.normalize(self.value(scene), dim=-1)
        alpha = torch.einsum("bnk,bnv->bkv", k, v)
        f_alpha = torch.einsum("bnhk,bkv->bnhv", q, alpha)
        graph = torch.einsum("bnv,vwk->bnkw", v, self.random_adjacency)  # G = v ⊙ A_rand
        graph = graph + v[:, :, None, :] + self.identity  # v + I, reshaped to (N, d, d), added to G
        f_graph = torch.einsum("bnhk,bnkv->bnhv", q, graph)  # F_G = q ⊙ G
        features = self.mlp((f_alpha + f_graph).reshape(batch, n, heads * d)) + scene
        return ObjectGraphOutput(features=features, object_logits=self.head(features)[..., 0], attention_map=alpha)


class GraspGraph(nn.Module):
    """Sec. 3.5: three graph convolutions on the object graph, score and level heads."""

    def __init__(self, config: GraphGraspConfig) -> None:
        super().__init__()
        self.config = config
        widths = (config.scene_dim, *config.gcn_widths)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.score = nn.Sequential(mlp((config.head_hidden,), widths[-1]), nn.Linear(config.head_hidden, 1))
        self.level = nn.Sequential(mlp((config.head_hidden,), widths[-1]), nn.Linear(config.head_hidden, 1))

    def forward(self, features: torch.Tensor, graph: GraphAdjacency) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, M, D) node features -> (features (B, M, C), score (B, M) in [0, 1], level (B, M) in [0, H_S])."""
        x = features
        for layer in self.layers:
            x = torch.relu(layer(graph.propagate(x)))  # ReLU(Â X W)
        score = torch.sigmoid(self.score(x)[..., 0])
        level = self.config.max_hop_level * torch.sigmoid(self.level(x)[..., 0])
        return x, score, level


@dataclass
class PoseOutput:
    view_logits: torch.Tensor  # (B, P, V)
    angle_logits: torch.Tensor  # (B, P, num_angles)
    depth_logits: torch.Tensor  # (B, P, len(depths))
    width: torch.Tensor  # (B, P) m, in [min_width, max_width]


class PoseHeads(nn.Module):
    """Sec. 3.6: GraspNet's view, angle, depth and width, per node, on one shared trunk."""

    def __init__(self, config: GraphGraspConfig) -> None:
        super().__init__()
        self.config = config
        hidden = config.head_hidden
        self.trunk = mlp((hidden, hidden), config.gcn_widths[-1])
        self.view = nn.Linear(hidden, config.num_views)
        self.angle = nn.Linear(hidden, config.num_angles)
        self.depth = nn.Linear(hidden, len(config.depths))
        self.width = nn.Linear(hidden, 1)

    def forward(self, features: torch.Tensor) -> PoseOutput:
        x = self.trunk(features)
        low, high = self.config.min_width, self.config.max_width
        return PoseOutput(
            view_logits=self.view(x),
            angle_logits=self.angle(x),
            depth_logits=self.depth(x),
            width=low + (high - low) * torch.sigmoid(self.width(x)[..., 0]),
        )


@dataclass
class GraphGraspOutput:
    """Everything the loss and the serving wrapper need; every index is into the input's N points."""

    object_logits: torch.Tensor  # (B, N)
    object_index: torch.Tensor  # (B, M) the object-graph nodes, highest object logit first
    node_grasp_score: torch.Tensor  # (B, M) S at the object-graph nodes, in [0, 1]
    node_hop_level: torch.Tensor  # (B, M) S_h at the object-graph nodes, in [0, max_hop_level]
    grasp_index: torch.Tensor  # (B, K) the grasp-graph nodes (Eq. 4), highest S first
    pose_index: torch.Tensor  # (B, P) where ``pose`` is: grasp_index, or object_index (all nodes)
    pose: PoseOutput
    global_feature: torch.Tensor | None  # (B, d_h) F_gl (Eq. 2); None without the local-global embedding
    attention_map: torch.Tensor | None  # (B, d, d) α of the object graph; None without the graph transformer


class GraphGrasp(nn.Module):
    """Scene graph -> object graph -> grasp graph -> grasp pose heads."""

    def __init__(self, config: GraphGraspConfig | None = None) -> None:
        super().__init__()
        config = config or GraphGraspConfig()
        self.config = config
        self.scene = SceneGraph(config)
        self.object = ObjectGraph(config)
        self.grasp = GraspGraph(config)
        self.pose = PoseHeads(config)

    def forward(
        self, points: torch.Tensor, normals: torch.Tensor | None = None, *, pose_at_all_nodes: bool = False
    ) -> GraphGraspOutput:
        """``pose_at_all_nodes``: the pose heads at every object-graph node instead of
        the top-K grasp nodes only, so that training supervises every labelled node
        (the top K of an untrained score are arbitrary points)."""
        cfg = self.config
        if cfg.use_normals != (normals is not None):
            raise ValueError(
                f"use_normals is {cfg.use_normals}: normals must be {'given' if cfg.use_normals else 'None'}"
            )
        # under the ONNX trace the card fixes N; the check is for eager callers
        if not torch.jit.is_tracing() and points.shape[1] != cfg.num_points:
            raise ValueError(f"points: {points.shape[1]} points, the config's num_points is {cfg.num_points}")
        points = points * cfg.input_scale  # every index below is into the caller's points all the same
        scene_graph = GraphAdjacency.from_points(
            points, cfg.neighbors, cfg.knn_chunk, min(2 * cfg.neighbors, cfg.num_points - 1)
        )
        scene = self.scene(points, normals, scene_graph)
        obj = self.object(scene.features)
        object_index = torch.topk(obj.object_logits, cfg.object_nodes, dim=1).indices
        node_points = gather_points(points, object_index)
        node_graph = GraphAdjacency.from_points(
            node_points, cfg.neighbors, cfg.knn_chunk, min(2 * cfg.neighbors, cfg.object_nodes - 1)
        )
        node_features, score, level = self.grasp(gather_points(obj.features, object_index), node_graph)
        grasp_node = torch.topk(score, cfg.grasp_nodes, dim=1).indices  # into the M nodes
        grasp_index = torch.gather(object_index, 1, grasp_node)
        if pose_at_all_nodes:
            pose, pose_index = self.pose(node_features), object_index
        else:
            pose, pose_index = self.pose(gather_points(node_features, grasp_node)), grasp_index
        return GraphGraspOutput(
            object_logits=obj.object_logits,
            object_index=object_index,
            node_grasp_score=score,
            node_hop_level=level,
            grasp_index=grasp_index,
            pose_index=pose_index,
            pose=pose,
            global_feature=scene.global_feature,
            attention_map=obj.attention_map,
        )


def parameter_count(net: nn.Module) -> int:
    """Trainable parameters (the paper's 3.2 M: ``PAPER_PARAMETERS``); A_rand is a buffer, not counted."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
