"""PyTorch reference of the trajectory controller, written from the definition in t2mjax/controller.py's
docstring (SYSTEM.md, "Controller"), stepped one frame at a time in a Python loop as the published one is.

Axis letters: B batch, T frames, K waypoints. Angles are psi = atan2(dz, dx). Its state_dict() key layout is
the one convert/controller.py reads:
  caption_proj.{weight,bias}   state_proj.{weight,bias}   next_proj.{weight,bias}
  memory.{embed,query,key,value,out}.{weight,bias}
  gru.{weight_ih,weight_hh,bias_ih,bias_hh}   (torch.nn.GRUCell)
  head_hidden.{weight,bias}   head_out.{weight,bias}
Test code only: the library never imports it.
"""

import math

import torch
from torch import nn


def wrap(angle):
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


class ReferenceMemory(nn.Module):
    def __init__(self, hidden_dim, memory_dim, out_dim):
        super().__init__()
        self.memory_dim = memory_dim
        self.embed = nn.Linear(4, memory_dim)
        self.query = nn.Linear(hidden_dim, memory_dim)
        self.key = nn.Linear(memory_dim, memory_dim)
        self.value = nn.Linear(memory_dim, memory_dim)
        self.out = nn.Linear(memory_dim, out_dim)

    def forward(self, h, features, open_mask):
        embedded = torch.tanh(self.embed(features))
        scores = (self.key(embedded) @ self.query(h).unsqueeze(-1)).squeeze(-1) / math.sqrt(self.memory_dim)
        scores = scores.masked_fill(~open_mask, float("-inf"))
        weights = torch.nan_to_num(torch.softmax(scores, dim=-1), nan=0.0)  # no open waypoint: a zero read
        return self.out((weights.unsqueeze(-1) * self.value(embedded)).sum(dim=1))


class ReferenceController(nn.Module):
    def __init__(self, caption_dim=512, hidden_dim=512, caption_embed_dim=256, state_embed_dim=64,
                 next_embed_dim=128, memory_dim=32, memory_out_dim=128, head_hidden_dim=256, num_next=4,
                 max_frames=300, fps=30.0, position_scale=4.0, speed_scale=0.05, max_turn_rate=0.25,
                 min_heading_distance=0.05, pursuit_prior=True, pursuit_gain=1.0, pursuit_radius=0.08,
                 pursuit_skip_frames=3, **_ignored):
        super().__init__()
        self.num_next, self.max_frames, self.fps = num_next, max_frames, fps
        self.position_scale, self.speed_scale, self.max_turn_rate = position_scale, speed_scale, max_turn_rate
        self.min_heading_distance = min_heading_distance
        self.pursuit_prior, self.pursuit_gain, self.pursuit_radius = pursuit_prior, pursuit_gain, pursuit_radius
        self.pursuit_skip_frames = pursuit_skip_frames
        self.caption_proj = nn.Linear(caption_dim, caption_embed_dim)
        self.state_proj = nn.Linear(5, state_embed_dim)
        self.next_proj = nn.Linear(5 * num_next, next_embed_dim)
        self.memory = ReferenceMemory(hidden_dim, memory_dim, memory_out_dim)
        self.gru = nn.GRUCell(state_embed_dim + next_embed_dim + memory_out_dim + caption_embed_dim, hidden_dim)
        self.head_hidden = nn.Linear(hidden_dim, head_hidden_dim)
        self.head_out = nn.Linear(head_hidden_dim, 3)

    def waypoint_features(self, waypoints, position, head, t):
        """[B, K, 4]: offset in the travel frame (forward, left) / scale, dt seconds, distance / max(dt, 1) / speed_scale."""
        dx = waypoints[..., 1] - position[:, :1]
        dz = waypoints[..., 2] - position[:, 1:]
        c, s = torch.cos(head).unsqueeze(1), torch.sin(head).unsqueeze(1)
        dt = waypoints[..., 0] - t
        distance = torch.sqrt(dx * dx + dz * dz)
        return torch.stack([(c * dx + s * dz) / self.position_scale, (c * dz - s * dx) / self.position_scale,
                            dt / self.fps, distance / torch.clamp(dt, min=1.0) / self.speed_scale], dim=-1)

    def initial_state(self, waypoints, mask):
        """Start at the frame-0 waypoint (else the origin), facing the first waypoint after frame 0 that is far enough."""
        starts, heads = [], []
        for b in range(waypoints.shape[0]):
            rows = sorted((row for row, valid in zip(waypoints[b].tolist(), mask[b].tolist()) if valid),
                          key=lambda row: row[0])
            start = next(((x, z) for frame, x, z in rows if frame == 0), (0.0, 0.0))
            head = 0.0
            for frame, x, z in rows:
                if frame > 0 and math.hypot(x - start[0], z - start[1]) >= self.min_heading_distance:
                    head = math.atan2(z - start[1], x - start[0])
                    break
            starts.append(start)
            heads.append(head)
        return torch.tensor(starts, dtype=torch.float32), torch.tensor(heads, dtype=torch.float32)

    def prior(self, features, open_mask):
        """Pure pursuit: aim at the first open waypoint at least pursuit_radius away or due in more than
        pursuit_skip_frames (else the last open one);
        speed pre-activation inverts softplus at its required speed times max(cos bearing, 0.1) (1e-3, standing,
        with none open); turn pre-activation gain * bearing, faded inside pursuit_radius."""
        batch = features.shape[0]
        if not self.pursuit_prior:
            return torch.zeros(batch), torch.zeros(batch)
        distance = self.position_scale * torch.sqrt(features[..., 0] ** 2 + features[..., 1] ** 2)
        # A near waypoint that is not due yet is a stop: aim at it rather than past it.
        due = features[..., 2] * self.fps
        far = open_mask & ((distance >= self.pursuit_radius) | (due > self.pursuit_skip_frames + 0.5))
        # One-hot of the chosen row: the first far open row, else the last open row (rows are in frame order).
        first_far = far & (torch.cumsum(far.long(), dim=1) == 1)
        open_count = torch.cumsum(open_mask.long(), dim=1)
        last_open = open_mask & (open_count == open_mask.sum(dim=1, keepdim=True))
        chosen = torch.where(far.any(dim=1, keepdim=True), first_far, last_open).float()
        forward, left, _, required = ((chosen.unsqueeze(-1) * features).sum(dim=1)).unbind(-1)
        chosen_distance = (chosen * distance).sum(dim=1)
        present = open_mask.any(dim=1)
        bearing = torch.atan2(left, forward)
        required = (required * torch.clamp(torch.cos(bearing), min=0.1)).clamp(1e-3, 50.0)
        required = torch.where(present, required, torch.full_like(required, 1e-3))
        prior_speed = torch.log(torch.expm1(required.double())).float()
        fade = torch.clamp(chosen_distance / self.pursuit_radius, max=1.0)
        prior_turn = torch.where(present, self.pursuit_gain * bearing * fade, torch.zeros_like(bearing))
        return prior_speed, prior_turn

    @torch.no_grad()
    def forward(self, caption, waypoints, mask, T):
        """-> P [B, T, 2], head [B, T], delta [B, T]."""
        batch = caption.shape[0]
        order = torch.argsort(torch.where(mask, waypoints[..., 0], torch.full_like(waypoints[..., 0], 1e9)), dim=1,
                              stable=True)
        waypoints = torch.gather(waypoints, 1, order.unsqueeze(-1).expand(-1, -1, 3))
        mask = torch.gather(mask, 1, order)
        position, head = self.initial_state(waypoints, mask)
        caption_embedded = self.caption_proj(caption)
        h = torch.zeros(batch, self.gru.hidden_size)
        positions, heads, deltas = [], [], []
        for t in range(T):
            features = self.waypoint_features(waypoints, position, head, float(t))
            open_mask = mask & (waypoints[..., 0] > t)
            # Rank of each open waypoint among the open ones (rows are in frame order): slot j is rank j.
            rank = torch.cumsum(open_mask.long(), dim=1) - 1
            slots = []
            for j in range(self.num_next):
                pick = (open_mask & (rank == j)).float().unsqueeze(-1)
                present = pick.sum(dim=1)
                slots.append(torch.cat([(pick * features).sum(dim=1), present], dim=-1))
            state = torch.cat([position / self.position_scale, torch.full((batch, 1), t / self.max_frames),
                               torch.cos(head).unsqueeze(1), torch.sin(head).unsqueeze(1)], dim=-1)
            gru_input = torch.cat([self.state_proj(state), self.next_proj(torch.cat(slots, dim=-1)),
                                   self.memory(h, features, open_mask), caption_embedded], dim=-1)
            h = self.gru(gru_input, h)
            out = self.head_out(torch.tanh(self.head_hidden(h)))
            prior_speed, prior_turn = self.prior(features, open_mask)
            speed = self.speed_scale * nn.functional.softplus(out[:, 0] + prior_speed)
            turn = self.max_turn_rate * torch.tanh(out[:, 1] + prior_turn)
            positions.append(position)
            heads.append(head)
            deltas.append(wrap(out[:, 2]))
            head = head + turn
            position = position + speed.unsqueeze(1) * torch.stack([torch.cos(head), torch.sin(head)], dim=1)
        return torch.stack(positions, 1), torch.stack(heads, 1), torch.stack(deltas, 1)
