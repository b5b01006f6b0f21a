"""Batched rotation helpers in torch, with MyoSuite's conventions (quaternions are w, x, y, z).

Each helper is a few whole-batch operations against small constant tables rather than one operation per
component: at the batch sizes of a CPU run the cost of a step is the number of operations, not their size.
The products are taken elementwise and summed, not with a matrix multiplication, which CUDA may run in TF32.
"""

from __future__ import annotations

import math

import torch

_CONSTANTS: dict[tuple, torch.Tensor] = {}


def constant(values: tuple, device: torch.device | str, dtype: torch.dtype = torch.float32) -> torch.Tensor:
  """The tensor of `values` (a tuple, nested for more dimensions) on `device`, made on the first call only.

  A tensor made from Python data is copied from the host, which on CUDA synchronises the stream; the task terms
  take their constants from here so that no step after the first copies anything.
  """
  key = (values, torch.device(device), dtype)
  value = _CONSTANTS.get(key)
  if value is None:
    value = _CONSTANTS[key] = torch.tensor(values, dtype=dtype, device=device)
  return value


def _hamilton_table(conjugate_b: bool) -> tuple[tuple[float, ...], ...]:
  """(4, 16) signs of a_i b_j (column 4 i + j) in each component of a ⊗ b, or of a ⊗ conj(b)."""
  # Component k of a ⊗ b is the sum of sign * a_i b_j over these (sign, i, j).
  terms = (
    ((1, 0, 0), (-1, 1, 1), (-1, 2, 2), (-1, 3, 3)),
    ((1, 0, 1), (1, 1, 0), (1, 2, 3), (-1, 3, 2)),
    ((1, 0, 2), (-1, 1, 3), (1, 2, 0), (1, 3, 1)),
    ((1, 0, 3), (1, 1, 2), (-1, 2, 1), (1, 3, 0)),
  )
  table = [[0.0] * 16 for _ in range(4)]
  for k, component in enumerate(terms):
    for sign, i, j in component:
      table[k][4 * i + j] = float(-sign if conjugate_b and j > 0 else sign)
  return tuple(tuple(row) for row in table)


_QUAT_MUL = _hamilton_table(conjugate_b=False)
_QUAT_MUL_CONJ = _hamilton_table(conjugate_b=True)


def _hamilton(a: torch.Tensor, b: torch.Tensor, table: tuple) -> torch.Tensor:
  """The (..., 4) sums of the products a_i b_j of (..., 4) quaternions weighted by a (4, 16) sign table."""
  outer = (a[..., :, None] * b[..., None, :]).flatten(-2)
  return (outer[..., None, :] * constant(table, a.device, a.dtype)).sum(-1)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
  """Hamilton product a ⊗ b of (..., 4) quaternions."""
  return _hamilton(a, b, _QUAT_MUL)


def quat_mul_conj(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
  """a ⊗ conj(b) of (..., 4) quaternions: the rotation from b to a when both are unit quaternions."""
  return _hamilton(a, b, _QUAT_MUL_CONJ)


def quat_conj(q: torch.Tensor) -> torch.Tensor:
  return q * constant((1.0, -1.0, -1.0, -1.0), q.device, q.dtype)


def _mat_to_quat_table() -> tuple[tuple[float, ...], ...]:
  """(16, 9) coefficients of the row-major matrix entries in the 4x4 candidates of `mat_to_quat`, flattened."""
  # Entry (i, j) of the candidates is the sum of sign * m[r][c] over these (sign, r, c), plus 1 on the diagonal.
  entries = (
    (((1, 0, 0), (1, 1, 1), (1, 2, 2)), ((1, 2, 1), (-1, 1, 2)), ((1, 0, 2), (-1, 2, 0)), ((1, 1, 0), (-1, 0, 1))),
    (((1, 2, 1), (-1, 1, 2)), ((1, 0, 0), (-1, 1, 1), (-1, 2, 2)), ((1, 0, 1), (1, 1, 0)), ((1, 0, 2), (1, 2, 0))),
    (((1, 0, 2), (-1, 2, 0)), ((1, 0, 1), (1, 1, 0)), ((-1, 0, 0), (1, 1, 1), (-1, 2, 2)), ((1, 1, 2), (1, 2, 1))),
    (((1, 1, 0), (-1, 0, 1)), ((1, 0, 2), (1, 2, 0)), ((1, 1, 2), (1, 2, 1)), ((-1, 0, 0), (-1, 1, 1), (1, 2, 2))),
  )
  table = [[0.0] * 9 for _ in range(16)]
  for i, row in enumerate(entries):
    for j, entry in enumerate(row):
      for sign, r, c in entry:
        table[4 * i + j][3 * r + c] = float(sign)
  return tuple(tuple(row) for row in table)


_MAT_TO_QUAT = _mat_to_quat_table()
_IDENTITY_4 = tuple(float(i % 5 == 0) for i in range(16))
"""The 4x4 identity, flattened: the 1 on the diagonal of the candidates."""


def mat_to_quat(mat: torch.Tensor) -> torch.Tensor:
  """Rotation matrices (..., 3, 3) to unit quaternions (..., 4) with w >= 0, as MyoSuite's `mat2quat`.

  MyoSuite takes the dominant eigenvector of a symmetric 4x4 matrix (Bar-Itzhack); for a proper rotation
  matrix that is the quaternion below, computed by the branch that avoids dividing by a small number.
  Row i of the candidates is 4 q_i q: (1 + m00 + m11 + m22, m21 − m12, m02 − m20, m10 − m01) for i = 0 and
  likewise for x, y and z; the row with the largest diagonal entry, 4 q_i², is the best conditioned.
  """
  entries = mat.flatten(-2)[..., None, :] * constant(_MAT_TO_QUAT, mat.device, mat.dtype)
  candidates = (entries.sum(-1) + constant(_IDENTITY_4, mat.device, mat.dtype)).unflatten(-1, (4, 4))
  best = candidates.diagonal(dim1=-2, dim2=-1).argmax(-1, keepdim=True)
  q = torch.gather(candidates, -2, best.unsqueeze(-1).expand(*best.shape, 4)).squeeze(-2)
  q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
  return torch.where(q[..., :1] < 0, -q, q)


def diff_angle(diff: torch.Tensor) -> torch.Tensor:
  """MyoSuite's rotation distance (...,) of a (..., 4) difference quaternion: |2 atan2(|v|, w)|, in [0, 2π]."""
  return (2.0 * torch.atan2(torch.linalg.vector_norm(diff[..., 1:], dim=-1), diff[..., 0])).abs()


def shortest_angle(diff: torch.Tensor) -> torch.Tensor:
  """The angle (...,) of the rotation of a (..., 4) difference quaternion the short way round, 2 atan2(|v|, |w|)
  in [0, π]: TCDM's rotation distance (pyquaternion's angle wrapped to [-π, π], its absolute value)."""
  return 2.0 * torch.atan2(torch.linalg.vector_norm(diff[..., 1:], dim=-1), diff[..., 0].abs())


def rotation_angle(q_obj: torch.Tensor, q_target: torch.Tensor) -> torch.Tensor:
  """MyoSuite's rotation distance (...,): |2 atan2(|v|, w)| of q_obj ⊗ conj(q_target), in [0, 2π].

  It is not folded to [0, π]: a target quaternion stored with w < 0 gives the long way round, exactly as
  MyoSuite's `quatDiff2Vel` does, so that the reward matches MyoSuite's.
  """
  return diff_angle(quat_mul_conj(q_obj, q_target))


def geodesic_angle(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
  """The smallest rotation angle (...,) between two orientations, in [0, π]."""
  dot = (q_a * q_b).sum(-1).abs().clamp(max=1.0)
  return 2.0 * torch.acos(dot)


def hinge_angular_velocity(qpos_rot: torch.Tensor, qvel_rot: torch.Tensor) -> torch.Tensor:
  """World angular velocity (..., 3) of a body on three nested hinges about x, then y, then z.

  The object rotates through OBJRx, OBJRy, OBJRz in that kinematic order, so its angular velocity is
  ωx·x + ωy·(Rx y) + ωz·(Rx Ry z), with Rx y = (0, ca, sa) and Rx Ry z = (sb, −sa cb, ca cb).
  """
  cos, sin = torch.cos(qpos_rot[..., :2]), torch.sin(qpos_rot[..., :2])
  ca, cb = cos.unbind(-1)
  sa, sb = sin.unbind(-1)
  wx, wy, wz = qvel_rot.unbind(-1)
  return torch.stack((wx + wz * sb, wy * ca - wz * (sa * cb), wy * sa + wz * (ca * cb)), -1)


TWO_PI = 2.0 * math.pi
