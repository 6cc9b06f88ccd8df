import torch

from act3d.model.rope3d import Rotary3D, rotary_matrix


def test_fast_rotation_matches_reference_matrix():
    dim = 24
    rope = Rotary3D(dim, position_scale=1.0)
    p = torch.tensor([0.3, -1.2, 2.5])
    x = torch.randn(dim, dtype=torch.float64)
    cos, sin = rope.angles(p[None])
    fast = Rotary3D.rotate(x.float()[None], cos, sin)[0].double()
    ref = rotary_matrix(p, dim) @ x
    assert torch.allclose(fast, ref, atol=1e-5)


def test_dot_product_depends_only_on_relative_position():
    dim = 60
    rope = Rotary3D(dim, position_scale=50.0)
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(dim, generator=g), torch.randn(dim, generator=g)
    pi, pj = torch.tensor([0.1, 0.2, 0.3]), torch.tensor([-0.05, 0.4, 0.12])

    def score(p1, p2):
        ra = Rotary3D.rotate(a[None], *rope.angles(p1[None]))
        rb = Rotary3D.rotate(b[None], *rope.angles(p2[None]))
        return float((ra * rb).sum())

    base = score(pi, pj)
    for shift in (torch.tensor([0.3, -0.7, 0.05]), torch.tensor([-0.2, 0.1, 0.9])):
        assert abs(score(pi + shift, pj + shift) - base) < 1e-4
    # and it does change with the relative position
    assert abs(score(pi, pj + torch.tensor([0.05, 0.0, 0.0])) - base) > 1e-3
    # the identity behind it: M(p_i)^T M(p_j) = M(p_j - p_i)
    M = rotary_matrix(pi * 50, dim).T @ rotary_matrix(pj * 50, dim)
    assert torch.allclose(M, rotary_matrix((pj - pi) * 50, dim), atol=1e-5)


def test_rotation_preserves_norm():
    rope = Rotary3D(36)
    x = torch.randn(10, 36)
    y = Rotary3D.rotate(x, *rope.angles(torch.randn(10, 3)))
    assert torch.allclose(x.norm(dim=-1), y.norm(dim=-1), atol=1e-5)
