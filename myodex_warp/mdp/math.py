"""Batched rotation helpers in torch, with MyoSuite's conventions (quaternions are w, x, y, z)."""

from __future__ import annotations

import math

import torch


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
  """Hamilton product a ⊗ b of (..., 4) quaternions."""
  aw, ax, ay, az = a.unbind(-1)
  bw, bx, by, bz = b.unbind(-1)
  return torch.stack(
    (
      aw * bw - ax * bx - ay * by - az * bz,
      aw * bx + ax * bw + ay * bz - az * by,
      aw * by - ax * bz + ay * bw + az * bx,
      aw * bz + ax * by - ay * bx + az * bw,
    ),
    dim=-1,
  )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
  return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def mat_to_quat(mat: torch.Tensor) -> torch.Tensor:
  """Rotation matrices (..., 3, 3) to unit quaternions (..., 4) with w >= 0, as MyoSuite's `mat2quat`.

  MyoSuite takes the dominant eigenvector of a symmetric 4x4 matrix (Bar-Itzhack); for a proper rotation
  matrix that is the quaternion below, computed by the branch that avoids dividing by a small number.
  """
  m00, m01, m02 = mat[..., 0, 0], mat[..., 0, 1], mat[..., 0, 2]
  m10, m11, m12 = mat[..., 1, 0], mat[..., 1, 1], mat[..., 1, 2]
  m20, m21, m22 = mat[..., 2, 0], mat[..., 2, 1], mat[..., 2, 2]
  candidates = torch.stack(
    (
      torch.stack((1.0 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01), -1),
      torch.stack((m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20), -1),
      torch.stack((m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21), -1),
      torch.stack((m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22), -1),
    ),
    dim=-2,
  )
  # Row i is 4 q_i q scaled by 1/q_i... up to a positive factor 4|q_i|; pick the row with the largest diagonal.
  diag = torch.stack((candidates[..., 0, 0], candidates[..., 1, 1], candidates[..., 2, 2], candidates[..., 3, 3]), -1)
  best = diag.argmax(-1, keepdim=True)
  q = torch.gather(candidates, -2, best.unsqueeze(-1).expand(*best.shape, 4)).squeeze(-2)
  q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
  return torch.where(q[..., :1] < 0, -q, q)


def rotation_angle(q_obj: torch.Tensor, q_target: torch.Tensor) -> torch.Tensor:
  """MyoSuite's rotation distance (...,): |2 atan2(|v|, w)| of q_obj ⊗ conj(q_target), in [0, 2π].

  It is not folded to [0, π]: a target quaternion stored with w < 0 gives the long way round, exactly as
  MyoSuite's `quatDiff2Vel` does, so that the reward matches MyoSuite's.
  """
  diff = quat_mul(q_obj, quat_conj(q_target))
  return (2.0 * torch.atan2(torch.linalg.vector_norm(diff[..., 1:], dim=-1), diff[..., 0])).abs()


def geodesic_angle(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
  """The smallest rotation angle (...,) between two orientations, in [0, π]."""
  dot = (q_a * q_b).sum(-1).abs().clamp(max=1.0)
  return 2.0 * torch.acos(dot)


def hinge_angular_velocity(qpos_rot: torch.Tensor, qvel_rot: torch.Tensor) -> torch.Tensor:
  """World angular velocity (..., 3) of a body on three nested hinges about x, then y, then z.

  The object rotates through OBJRx, OBJRy, OBJRz in that kinematic order, so its angular velocity is
  ωx·x + ωy·(Rx y) + ωz·(Rx Ry z).
  """
  a, b = qpos_rot[..., 0], qpos_rot[..., 1]
  wx, wy, wz = qvel_rot.unbind(-1)
  ca, sa, cb, sb = torch.cos(a), torch.sin(a), torch.cos(b), torch.sin(b)
  axis_y = torch.stack((torch.zeros_like(a), ca, sa), -1)
  axis_z = torch.stack((sb, -sa * cb, ca * cb), -1)
  axis_x = torch.zeros_like(axis_y)
  axis_x[..., 0] = 1.0
  return wx[..., None] * axis_x + wy[..., None] * axis_y + wz[..., None] * axis_z


TWO_PI = 2.0 * math.pi
