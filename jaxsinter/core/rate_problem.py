"""The inertia-free rate problem of a sintering packing (docs/physics.md §2.2).

Every contact force is linear in the relative velocities, so at each instant the particle
velocities w_i (fluctuations about the affine field), the scaled spins W_i = R_i omega_i and
the symmetric cell strain rate D minimise the convex quadratic

    Phi(u) = 1/2 sum_c [c_n (g_c . n_c)^2 + c_t |g_c - (g_c . n_c) n_c|^2]
             - sum_c N_s,c n_c . g_c  - V sigma_ext : D
             + 1/2 sum_c [c_r |Omega_c - (Omega_c . n_c) n_c|^2 + c_w (Omega_c . n_c)^2]
             + 1/2 sum_i eps_i (|w_i|^2 + |W_i|^2) + 1/2 eps_cell |e|^2

with g_c = D l_c + w_j - w_i + [n_c]x (W_i + W_j) the relative velocity of j with respect
to i at the contact (l_c = x_j - x_i through periodic images, n_c = l_c / |l_c|), and
delta_dot_c = -g_c . n_c. The neck-moment terms (c_r bending, c_w twisting, of the relative
rotation rate Omega_c = W_j / R_j - W_i / R_i; :mod:`jaxsinter.core.contact`) are present only when
the contacts carry them (``build_contacts(..., bending=True)``); without them rolling of a
particle on its neighbour dissipates nothing, and its resistance is eps alone. Stationarity of Phi in w is force balance on each particle, in W
moment balance, in the free components of D zero (or prescribed) cell stress. The
minimiser solves one sparse symmetric positive-definite system K u = b, solved here by
block-Jacobi preconditioned conjugate gradients with a warm start, wrapped in
``lax.custom_linear_solve`` so that forward and reverse derivatives use the implicit
function theorem instead of differentiating the iterations.

Units: unknowns are velocities (the strain-rate block is stored as D * L_ref, L_ref the
cell length), so every residual row is a force. Coefficients may be given per unit of
reduced time Theta (Delta_b replaced by Delta_b / Delta_ref); velocities are then dx/dTheta.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.flatten_util import ravel_pytree

from jax_md import space

from ..errors import InputError
from . import contact

# Voigt order of the 6 strain-rate / stress components.
VOIGT = ("xx", "yy", "zz", "yz", "xz", "xy")
_VOIGT_IJ = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


class Unknowns(NamedTuple):
    """Unknown rates, structure-of-arrays: w (3,N) fluctuation velocities, spin (3,N) = R_i omega_i
    (shape (3,0) when rotations are off, so that the solver carries no dead unknowns),
    e (6,) = D L_ref in Voigt order."""

    w: jnp.ndarray
    spin: jnp.ndarray
    e: jnp.ndarray


class Contacts(NamedTuple):
    """Per-pair data of the neighbour list (P pairs; padded pairs have valid = False).

    Structure-of-arrays layout (vectors are (3,P)), which XLA's CPU backend runs ~2x faster.
    i, j: (P,) particle indices (padding replaced by 0); valid: pair exists; active: delta > 0.
    l: (3,P) branch vector x_j - x_i (m); n: (3,P) unit normal; delta: (P,) indentation (m);
    R_i, R_j, R_star: (P,) radii (m); a_sq: (P,) squared neck radius (m^2);
    c_n, c_t: (P,) normal / tangential damping (N s/m, or per unit reduced time);
    c_r, c_w: (P,) neck bending / twisting coefficients (N m s, or per unit reduced time), or
    None when the contacts carry no neck moments (``build_contacts(..., bending=False)``);
    f_s: (P,) sintering force N_s (N, tensile < 0), zero where inactive.
    """

    i: jnp.ndarray
    j: jnp.ndarray
    valid: jnp.ndarray
    active: jnp.ndarray
    l: jnp.ndarray
    n: jnp.ndarray
    delta: jnp.ndarray
    R_i: jnp.ndarray
    R_j: jnp.ndarray
    R_star: jnp.ndarray
    a_sq: jnp.ndarray
    c_n: jnp.ndarray
    c_t: jnp.ndarray
    f_s: jnp.ndarray
    c_r: jnp.ndarray | None = None
    c_w: jnp.ndarray | None = None

    @property
    def has_moments(self) -> bool:
        """Static (pytree structure): whether the neck moments are part of the operator."""
        return self.c_r is not None


class PairList(NamedTuple):
    """A neighbour list as the step uses it: idx (2,P) int32 pairs (padding = N), and ends (K,N)
    int32 or None: ends[k, n] is the slot of particle n's k-th pair end in the (2P,) array
    [j ends; i ends] (padding 2P, a zero slot), built on the host (``jaxsinter.run.neighbours.pair_ends``).
    With ``ends`` each CG product sums its per-pair forces onto the particles by K gathers of N
    slots instead of a scatter-add of 2P values (XLA's CPU scatter runs serially); on the tiled
    dp3D packing (at most 12 ends per particle) a step cost 0.82-0.92x of the scatter's at
    N = 3 200 and 25 600, with and without rotations (``python -m jaxsinter.bench engine``, row (g)).
    The K gathers are unrolled (as a loop, or as one (3,K,N) gather and a sum, they lost the gain),
    which lengthens the chunk's compilation by about 2 s (measured at N = 100: XLA 6.7-7.2 s against
    4.8-5.7 s): the driver builds the table only from ``ENDS_TABLE_MIN_PARTICLES`` particles on."""

    idx: jnp.ndarray
    ends: jnp.ndarray | None = None


class SolveInfo(NamedTuple):
    iterations: jnp.ndarray
    residual: jnp.ndarray


def dot3(a, b):
    """(P,) per-contact dot products of two (3,P) arrays.

    Written out because XLA's CPU backend runs ``jnp.sum(a * b, axis=0)`` over the short leading
    axis 13x slower at P = 25 600 and 17x at P = 204 800 (measured; it is what made the cost per
    particle-step grow with N).
    """
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def sym_from_voigt(e):
    """(6,) Voigt vector -> symmetric (3,3) matrix."""
    return jnp.array([[e[0], e[5], e[4]], [e[5], e[1], e[3]], [e[4], e[3], e[2]]])


def voigt_from_matrix_sum(m):
    """Transpose of sym_from_voigt: (3,3) -> (6,), off-diagonal entries m_ab + m_ba."""
    return jnp.stack([m[0, 0], m[1, 1], m[2, 2], m[1, 2] + m[2, 1], m[0, 2] + m[2, 0], m[0, 1] + m[1, 0]])


def contact_velocity(u: Unknowns, c: Contacts, L_ref, rotations: bool):
    """g_c (3,P): velocity of j relative to i at each contact, linear in u."""
    D = sym_from_voigt(u.e) / L_ref
    g = D @ c.l + u.w[:, c.j] - u.w[:, c.i]
    if rotations:
        g = g + jnp.cross(c.n, u.spin[:, c.i] + u.spin[:, c.j], axis=0)
    return jnp.where(c.valid, g, 0.0)


def relative_rotation(spin, c: Contacts):
    """Omega_c (3,P) = omega_j - omega_i at each contact (1/s or per unit Theta), from spin = R omega."""
    return jnp.where(c.valid, spin[:, c.j] / c.R_j - spin[:, c.i] / c.R_i, 0.0)


def neck_moment(omega, c: Contacts):
    """Resisting neck moment magnitude C_rot Omega (3,P): c_r on the in-plane part, c_w on the normal part."""
    on = dot3(omega, c.n)
    return c.c_r * omega + ((c.c_w - c.c_r) * on) * c.n


def neck_moment_transpose(m, c: Contacts, n_particles: int):
    """(3,N) generalised forces on the spins of moments m (3,P): +m / R_j on j, -m / R_i on i."""
    m = jnp.where(c.valid, m, 0.0)
    return _scatter_ends(m / c.R_j, -m / c.R_i, c, n_particles)


def _scatter_ends(v_j, v_i, c: Contacts, n_particles: int):
    """(..., N) sums of per-pair values (..., P): v_j onto particle j, v_i onto i (one scatter of 2P)."""
    ij = jnp.concatenate([c.j, c.i])
    vals = jnp.concatenate([v_j, v_i], axis=-1)
    return jnp.zeros(v_j.shape[:-1] + (n_particles,), v_j.dtype).at[..., ij].add(vals)


def contact_velocity_transpose(f, c: Contacts, n_particles: int, L_ref, rotations: bool) -> Unknowns:
    """J^T f: scatter per-contact generalised forces f (3,P) back to the unknowns."""
    f = jnp.where(c.valid, f, 0.0)
    w, spin = _particle_rows(f, c, n_particles, rotations)
    return Unknowns(w, spin, cell_rows(f, c, L_ref))


def _particle_rows(f, c: Contacts, n_particles: int, rotations: bool):
    """(w, spin) rows of J^T f for per-contact forces f (3,P) already masked to valid pairs."""
    w = _scatter_ends(f, -f, c, n_particles)
    if rotations:
        t = -jnp.cross(c.n, f, axis=0)  # d(f . (n x W))/dW = f x n = -(n x f)
        spin = _scatter_ends(t, t, c, n_particles)
    else:
        spin = jnp.zeros((3, 0), f.dtype)
    return w, spin


def cell_rows(f, c: Contacts, L_ref):
    """(6,) cell rows G^T f of J^T f (Voigt): d(sum_c f_c . D l_c)/de with D = sym(e) / L_ref."""
    return voigt_from_matrix_sum(f @ c.l.T) / L_ref


def cell_velocity(e, c: Contacts, L_ref):
    """(3,P) G e = D l_c: the relative velocity at each contact of a cell strain rate alone."""
    return jnp.where(c.valid, (sym_from_voigt(e) / L_ref) @ c.l, 0.0)


def apply_damping(g, c: Contacts):
    """C g = c_t g + (c_n - c_t)(g.n) n, per contact ((3,P))."""
    gn = dot3(g, c.n)
    return c.c_t * g + ((c.c_n - c.c_t) * gn) * c.n


def regularisation(c: Contacts, n_particles: int, rel):
    """Per-particle drag eps_i = rel * (mean c_n of i's contacts), or of all contacts for a rattler;
    and eps_cell = rel * sum c_n for the cell block. Makes K positive definite (rattlers, free
    spins, rigid translation) while staying ``rel`` below each particle's own damping."""
    ones = c.active.astype(c.c_n.dtype)
    s = _scatter_ends(c.c_n, c.c_n, c, n_particles)
    k = _scatter_ends(ones, ones, c, n_particles)
    total = jnp.sum(c.c_n)
    mean = jnp.where(total > 0, total / jnp.maximum(jnp.sum(ones), 1.0), 1.0)
    eps = rel * jnp.where(k > 0, s / jnp.maximum(k, 1.0), mean)
    return eps, rel * jnp.where(total > 0, total, 1.0)


def make_matvec(c: Contacts, n_particles: int, L_ref, eps, free_mask, rotations: bool):
    """K u restricted to the free unknowns (identity on prescribed strain-rate components).

    eps = (eps_particles (N,), eps_cell) from :func:`regularisation`; the neck moments enter
    when ``c`` carries them (and ``rotations``).
    """
    eps, eps_cell = eps

    def matvec(u: Unknowns) -> Unknowns:
        uf = u._replace(e=u.e * free_mask)
        g = contact_velocity(uf, c, L_ref, rotations)
        k = contact_velocity_transpose(apply_damping(g, c), c, n_particles, L_ref, rotations)
        spin = k.spin + eps * uf.spin if rotations else u.spin
        if rotations and c.has_moments:
            spin = spin + neck_moment_transpose(neck_moment(relative_rotation(uf.spin, c), c), c, n_particles)
        return Unknowns(k.w + eps * uf.w, spin, (k.e + eps_cell * uf.e) * free_mask + u.e * (1.0 - free_mask))

    return matvec


def prescribed_rows(e_fixed, c: Contacts, n_particles: int, L_ref, eps_cell, rotations: bool) -> Unknowns:
    """K u of a cell strain rate alone (u = (0, 0, e_fixed), every component free): the forces of the
    affine velocities D l_c through the damping, and the cell drag; what :func:`make_matvec` gives
    for it (no particle velocity, so no spin drag and no neck moment), without its gathers."""
    f = apply_damping(cell_velocity(e_fixed, c, L_ref), c)
    k = contact_velocity_transpose(f, c, n_particles, L_ref, rotations)
    return k._replace(e=k.e + eps_cell * e_fixed)


def _inv3(A):
    """Inverse of a batch of 3x3 matrices stored as (3,3,N) (cofactor formula, elementwise)."""
    a, b, c_ = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, k = A[2, 0], A[2, 1], A[2, 2]
    co = jnp.stack([jnp.stack([e * k - f * h, c_ * h - b * k, b * f - c_ * e]),
                    jnp.stack([f * g - d * k, a * k - c_ * g, c_ * d - a * f]),
                    jnp.stack([d * h - e * g, b * g - a * h, a * e - b * d])])
    det = a * co[0, 0] + b * co[1, 0] + c_ * co[2, 0]
    return co / det


def _masked(x, valid):
    return jnp.where(valid, x, 0.0)


def particle_blocks(c: Contacts, n_particles: int, eps_particles, rotations: bool):
    """(d,d,N) inverse of each particle's diagonal block of K (d = 6: w and spin, d = 3: w alone).

    With rotations a contact couples the w and spin of each of its particles through the
    tangential damping: g = w_j - w_i + [n]x (W_i + W_j) gives the block
    [[C, -/+ c_t [n]x], [-/+ c_t [n]x^T, c_t (I - n n)]] on end i / j (C [n]x = c_t [n]x since
    n n [n]x = 0). A particle rolling on its neighbour (w_t = n x W) is a soft mode of that
    coupled block, which two separate 3x3 blocks do not see: the 6x6 block halves the CG
    iterations per step on the alumina realisation (measured: 107 -> 48 in its first 40 steps).
    Conditioning: each 3x3 diagonal part is lifted by max(eps_i, 1e-7 * its mean diagonal), so that
    the cofactor inverses below keep their sign (a one-contact particle's blocks have eigenvalues
    up to 1e15 apart); the lifted 6x6 block then has condition number <= ~1e7, and so has the
    Schur complement S of its w part, through which it is inverted (all elementwise on (3,3,N)).
    """
    v = c.valid
    nn = c.n[:, None, :] * c.n[None, :, :]  # (3,3,P)
    eye = jnp.eye(3, dtype=c.l.dtype)[:, :, None]
    ct = _masked(c.c_t, v)
    Ct = ct * (eye - nn)
    Cc = _masked(c.c_n, v) * nn + Ct

    def lifting(B):
        return jnp.maximum(eps_particles, 1e-7 * (B[0, 0] + B[1, 1] + B[2, 2]) / 3.0) * eye

    def lift(B):
        return B + lifting(B)

    if not rotations:
        return _inv3(lift(_scatter_ends(Cc, Cc, c, n_particles)))
    Cs_j = Cs_i = Ct
    if c.has_moments:
        Cr = _masked(c.c_r, v) * (eye - nn) + _masked(c.c_w, v) * nn
        Cs_j, Cs_i = Ct + Cr / c.R_j**2, Ct + Cr / c.R_i**2
    n1, n2, n3 = c.n
    z = jnp.zeros_like(n1)
    cross = ct * jnp.stack([jnp.stack([z, -n3, n2]), jnp.stack([n3, z, -n1]), jnp.stack([-n2, n1, z])])  # c_t [n]x
    # the w-w, spin-spin and w-spin (3,3,N) blocks summed by one scatter
    A, Bs, Bx = _scatter_ends(jnp.stack([Cc, Cs_j, cross]), jnp.stack([Cc, Cs_i, -cross]), c, n_particles)
    A, D, lift_s = lift(A), lift(Bs), lifting(Bs)
    mm = lambda X, Y: sum(X[:, k][:, None] * Y[k][None] for k in range(3))  # noqa: E731  (3,3,N) products
    T = lambda X: jnp.transpose(X, (1, 0, 2))  # noqa: E731
    Ainv = _inv3(A)
    AiB = mm(Ainv, Bx)
    # S = D - Bx^T A^-1 Bx cancels down to the rolling and twisting stiffness, which can be the
    # lift alone (~1e-7 of D; one-contact particles of the dp3D packing, c_n ~ 1e-7 c_t), with a
    # round-off estimated at ~1e-9 of D: S is lifted once more by the spin part's lift, so that it
    # stays SPD, and so does the block inverse (congruent to diag(A^-1, S^-1)); a safeguard argued,
    # not measured
    # (products symmetrised: an asymmetry of 1e-4 in these blocks, measured on the dp3D packing
    # with rotations, stalls CG at a residual of 4e-5 in 2 000 iterations)
    sym = lambda X: 0.5 * (X + T(X))  # noqa: E731
    Sinv = _inv3(sym(D - mm(T(Bx), AiB)) + lift_s)
    top_right = -mm(AiB, Sinv)
    top_left = sym(Ainv - mm(top_right, T(AiB)))
    return jnp.concatenate([jnp.concatenate([top_left, top_right], axis=1),
                            jnp.concatenate([T(top_right), Sinv], axis=1)], axis=0)


def _apply_blocks(Binv, r):
    """(d,N) Binv r per particle for Binv (d,d,N)."""
    return sum(Binv[:, k] * r[k] for k in range(r.shape[0]))


def block_jacobi(c: Contacts, n_particles: int, L_ref, eps, free_mask, rotations: bool):
    """Block-Jacobi preconditioner: each particle's (w, spin) block (:func:`particle_blocks`),
    dense 6x6 for the cell block."""
    eps, eps_cell = eps
    Binv = particle_blocks(c, n_particles, eps, rotations)
    Be_inv = jnp.linalg.inv(cell_block(c, L_ref, eps_cell, free_mask))

    def precond(r: Unknowns) -> Unknowns:
        if rotations:
            z = _apply_blocks(Binv, jnp.concatenate([r.w, r.spin]))
            return Unknowns(z[:3], z[3:], Be_inv @ r.e)
        return Unknowns(_apply_blocks(Binv, r.w), r.spin, Be_inv @ r.e)

    return precond


def cell_block(c: Contacts, L_ref, eps_cell, free_mask):
    """(6,6) cell-cell block E = G^T C G + eps_cell I of K on the free components, identity on the
    prescribed ones (G e = D l_c, C the per-contact damping, zero on invalid pairs).

    E_km = sum_p c_t G_k.G_m + (c_n - c_t)(G_k.n)(G_m.n), the 21 distinct entries each one sum over
    the pairs of written-out (P,) products: XLA's CPU backend took 4x longer for them as one
    reduction of a (6,6,P) product of stacked columns, and 60 ms at N = 25 600 as (6,P) x (P,6)
    products (3.9 ms at N = 3 200 as an einsum over (3,6,P) x (3,3,P) x (3,6,P)).
    """
    l = _masked(c.l, c.valid) / L_ref
    n = _masked(c.n, c.valid)
    ct, dcn = _masked(c.c_t, c.valid), _masked(c.c_n - c.c_t, c.valid)
    # column k = (a, b) of G: E_(ab) l, E_(ab) symmetric with ones at (a, b), (b, a); rows as
    # {r: (P,) array}, the absent rows zero
    cols = []
    for (a, b) in _VOIGT_IJ:
        cols.append({a: l[b]} if a == b else {a: l[b], b: l[a]})
    Gn = [sum(col[r] * n[r] for r in col) for col in cols]
    ent = {}
    for k in range(6):
        for m in range(k, 6):
            common = [r for r in cols[k] if r in cols[m]]
            e = dcn * Gn[k] * Gn[m]
            if common:
                e = e + ct * sum(cols[k][r] * cols[m][r] for r in common)
            ent[k, m] = jnp.sum(e)
    Be = jnp.stack([jnp.stack([ent[min(k, m), max(k, m)] for m in range(6)]) for k in range(6)])
    Be = Be + eps_cell * jnp.eye(6, dtype=l.dtype)
    P = jnp.diag(free_mask)
    return P @ Be @ P + jnp.diag(1.0 - free_mask)


def _dot(a, b):
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def _axpy(alpha, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: alpha * xi + yi, x, y)


def pcg(matvec, b, x0, precond, tol, maxiter: int, fixed_iterations: int = 0,
        norm_rhs: Unknowns | None = None, norm_sq=None):
    """Preconditioned conjugate gradients, pure and jit/vmap-able (lax.while_loop).

    Stops when the preconditioned residual r^T M r <= tol^2 b^T M b. With the block-Jacobi M
    this measures velocity errors rather than force errors, so that loosely bonded
    particles (damping 17 decades below the mean) are resolved as well as the others.
    ``fixed_iterations > 0`` runs exactly that many iterations instead (no stopping test), so
    that a vmapped batch and a single run take identical iterations (bitwise-comparable sweeps).
    ``norm_rhs``: the right-hand side whose M-norm sets the threshold (default ``b``; the
    eliminated system passes the full one, so that its particle residual meets the same test);
    ``norm_sq``: that M-norm squared itself, instead of ``norm_rhs``. b, x0: Unknowns or any pytree
    of arrays (the fused operator of :func:`solve_rates` passes one (d,N) array).
    Returns (x, SolveInfo(iterations, relative preconditioned residual)).
    """
    Mb = precond(b)
    bMb = _dot(b, Mb)
    ref = norm_sq if norm_sq is not None else bMb if norm_rhs is None else _dot(norm_rhs, precond(norm_rhs))
    r0 = _axpy(-1.0, matvec(x0), b)
    z0 = precond(r0)
    rz0 = _dot(r0, z0)
    # the warm start is kept only when it beats x = 0 (it does not for the tangent solves
    # that lax.custom_linear_solve runs with the same solver)
    use_warm = rz0 < bMb
    pick = lambda a, c: jax.tree_util.tree_map(lambda u, v: jnp.where(use_warm, u, v), a, c)
    x0 = pick(x0, jax.tree_util.tree_map(jnp.zeros_like, x0))
    r0, z0 = pick(r0, b), pick(z0, Mb)
    rz0 = jnp.where(use_warm, rz0, bMb)
    thresh = tol**2 * ref

    def cond(state):
        k, x, r, z, p, rz = state
        if fixed_iterations > 0:
            return k < fixed_iterations
        return (k < maxiter) & (rz > thresh) & (bMb > 0)

    def body(state):
        k, x, r, z, p, rz = state
        Ap = matvec(p)
        pAp = _dot(p, Ap)
        alpha = rz / jnp.where(pAp == 0, 1.0, pAp)
        x = _axpy(alpha, p, x)
        r = _axpy(-alpha, Ap, r)
        z = precond(r)
        rz_new = _dot(r, z)
        beta = jnp.where(rz == 0, 0.0, rz_new / jnp.where(rz == 0, 1.0, rz))
        p = _axpy(beta, p, z)
        return k + 1, x, r, z, p, rz_new

    k, x, r, _, _, rz = lax.while_loop(cond, body, (jnp.array(0), x0, r0, z0, z0, rz0))
    return x, SolveInfo(k, jnp.sqrt(jnp.abs(rz) / jnp.where(ref == 0, 1.0, ref)))


class ParticleOperator(NamedTuple):
    """The eliminated system on a flat (d,N) particle array X = [w; spin] (d = 6, or 3 without
    rotations), assembled once per step (:func:`make_particle_operator`).

    apply(X): Schur product (A - C E^-1 C^T) X; precond(R): block-Jacobi M R
    (:func:`particle_blocks`); reduce_rhs(b) -> (d,N); recover(X, b) -> Unknowns (e from the
    cell rows); norm_sq(b): b^T M_full b of the full right-hand side (the CG threshold's scale).
    """

    apply: object
    precond: object
    reduce_rhs: object
    recover: object
    norm_sq: object
    coarse_matrix: object = None  # (3A,3A) Z^T S Z of the coarse correction, None without aggregates


def make_particle_operator(c: Contacts, n_particles: int, L_ref, eps, free_mask, rotations: bool,
                           ends=None, aggregates=None) -> ParticleOperator:
    """Exact elimination of the 6 cell unknowns (their Schur complement on the particles), as CG uses it.

    With K = [[A, C], [C^T, E]] (particles, cell), the cell rows give e = E^-1 (b_e - C^T u_p)
    exactly, and the particles solve (A - C E^-1 C^T) u_p = b_p - C E^-1 b_e, which is symmetric
    positive definite. Conjugate gradients then run on the particles only, and the cell rows
    (the macroscopic stress balance) hold to round-off whatever the CG tolerance: at the default
    ``cg_tol`` free sintering is stress-free.

    Everything that does not change within a step is formed here once: coefficients masked to
    the valid pairs (no ``where`` inside the iterations), the inverse cell block, the particle
    blocks of the preconditioner. One product is then one gather of w (and one of the spins) at
    the 2P pair ends, the contact velocities, damping and neck moments, the cell correction, and
    one sum of the forces on w (and of the moments on the spins) onto the particles (through the
    ``ends`` table of :class:`PairList` when given, else a scatter-add); CG iterates on one (d,N)
    array instead of a pytree of three.

    ``aggregates`` = (agg (N,) int, A): adds the coarse correction of :func:`coarse_translations`
    (particle ``i`` in aggregate ``agg[i]`` of ``A``) to the block-Jacobi preconditioner.
    """
    eps_p, eps_cell = eps
    N, P = n_particles, c.i.shape[0]
    v = c.valid
    n = _masked(c.n, v)
    l = _masked(c.l, v) / L_ref
    ct = _masked(c.c_t, v)
    dcn = _masked(c.c_n - c.c_t, v)
    ij = jnp.concatenate([c.j, c.i])
    moments = rotations and c.has_moments
    if moments:
        rj, ri = _masked(1.0 / c.R_j, v), _masked(1.0 / c.R_i, v)
        cr, dcw = _masked(c.c_r, v), _masked(c.c_w - c.c_r, v)
    E_inv = jnp.linalg.inv(cell_block(c, L_ref, eps_cell, free_mask))
    E_free = E_inv * free_mask[:, None] * free_mask[None, :]
    Binv = particle_blocks(c, N, eps_p, rotations)

    def damp(g):
        return ct * g + (dcn * dot3(g, n)) * n

    # G^T f and G e written out over the pairs: as f @ l.T (a (3,3) output summed over P) XLA:CPU
    # hands G^T f to a library dot that took 1.8 ms of a 6.6 ms CG iteration at N = 25 600
    # (P = 185 000); the six products and one row sum took 1.1 ms there, and six separate sums more
    def cell_of(f):  # G^T f (6,), l already divided by L_ref
        f0, f1, f2 = f
        l0, l1, l2 = l
        return jnp.sum(jnp.stack([f0 * l0, f1 * l1, f2 * l2, f1 * l2 + f2 * l1, f0 * l2 + f2 * l0,
                                  f0 * l1 + f1 * l0]), axis=1)

    def strain_velocity(e):  # G e (3,P) = sym(e) l
        l0, l1, l2 = l
        return jnp.stack([e[0] * l0 + e[5] * l1 + e[4] * l2, e[5] * l0 + e[1] * l1 + e[3] * l2,
                          e[4] * l0 + e[3] * l1 + e[2] * l2])

    if ends is not None:
        # the ends table's slots in [j ends; i ends] as (pair, weight): the j end of a pair takes +f and
        # the i end -f, so that the force sum gathers f itself (no (3, 2P) copy [f, -f] per product);
        # the padding slot 2P has weight 0
        end_pair = jnp.where(ends < P, ends, jnp.where(ends < 2 * P, ends - P, 0))
        end_sign = jnp.where(ends < P, 1.0, jnp.where(ends < 2 * P, -1.0, 0.0)).astype(n.dtype)
        end_listed = jnp.abs(end_sign)
        if moments:  # the neck moment's lever on each end: +m / R_j on j, -m / R_i on i
            end_lever = end_sign * jnp.where(ends < P, rj[end_pair], ri[end_pair])

    def gather_sum(vals, weights):
        """(3,N) sum over each particle's ends of vals (3,P) at the end's pair, times its weight (K,N)."""
        out = 0.0
        for k in range(ends.shape[0]):  # one (3,N) gather per row of the table, fused with the sum
            out = out + weights[k] * vals[:, end_pair[k]]
        return out

    def to_particles(vals):
        """(3,N) sums of per-end values vals (3, 2P) onto their particles ([j ends; i ends]), by scatter-add."""
        return jnp.zeros((3, N), vals.dtype).at[:, ij].add(vals)

    def scatter(f, X_ends=None):
        """(d,N) particle rows of per-contact forces f (3,P) (+ the neck moments of X_ends)."""
        rows_w = to_particles(jnp.concatenate([f, -f], axis=1)) if ends is None else gather_sum(f, end_sign)
        if not rotations:
            return rows_w
        t = -jnp.cross(n, f, axis=0)
        m = None
        if X_ends is not None and moments:
            sj, si = X_ends
            om = sj * rj - si * ri
            m = cr * om + (dcw * dot3(om, n)) * n
        if ends is not None:
            rows_s = gather_sum(t, end_listed)
            if m is not None:
                rows_s = rows_s + gather_sum(m, end_lever)
        else:
            tj, ti = (t, t) if m is None else (t + m * rj, t - m * ri)
            rows_s = to_particles(jnp.concatenate([tj, ti], axis=1))
        return jnp.concatenate([rows_w, rows_s])

    def velocity(X):
        # w and spin gathered (and scattered) as (3, 2P) each: XLA's CPU backend lays a (6, 2P)
        # gather out pair-major and copies it once per use (measured slower than the former
        # separate gathers on the alumina case; the (3, 2P) form was not)
        We = X[:3, ij]
        g = We[:, :P] - We[:, P:]
        if rotations:
            Se = X[3:, ij]
            sj, si = Se[:, :P], Se[:, P:]
            return g + jnp.cross(n, si + sj, axis=0), (sj, si)
        return g, None

    def apply(X):
        # the cell correction on the pair forces, before their one sum onto the particles (measured
        # faster at N = 25 600 than applying a (6, d, N) particle-space coupling twice per product)
        g, ends_X = velocity(X)
        f = damp(g)
        de = E_free @ cell_of(f)
        return scatter(f - damp(strain_velocity(de)), ends_X) + eps_p * X

    Kc = None
    if aggregates is None:
        def precond(R):
            return _apply_blocks(Binv, R)
    else:
        def translation_cell_rows(e):  # w rows of C e: the cell coupling of K, as apply has it
            return scatter(damp(strain_velocity(e)))[:3]

        Kc = coarse_matrix(c, N, *aggregates, eps_p, ct, dcn, n, E_free, translation_cell_rows)
        coarse = coarse_translations(Kc, *aggregates)

        def precond(R):
            return _apply_blocks(Binv, R).at[:3].add(coarse(R[:3]))

    def flat(b: Unknowns):
        return jnp.concatenate([b.w, b.spin]) if rotations else b.w

    def reduce_rhs(b: Unknowns):
        return flat(b) - scatter(damp(strain_velocity(E_free @ b.e)))

    def recover(X, b: Unknowns) -> Unknowns:
        g, _ = velocity(X)
        e = E_inv @ (b.e - cell_of(damp(g)) * free_mask)
        return Unknowns(X[:3], X[3:] if rotations else b.spin[:, :0], e)

    def norm_sq(b: Unknowns):
        bp = flat(b)
        return jnp.vdot(bp, precond(bp)) + jnp.vdot(b.e, E_inv @ b.e)

    return ParticleOperator(apply, precond, reduce_rhs, recover, norm_sq, Kc)


def cell_bins(s, bins):
    """(N,) index of each particle's box in a (bx, by, bz) grid of the cell (fractional positions s
    (N,3), taken modulo 1): the aggregates of :func:`coarse_translations`; and the box count."""
    if len(bins) != 3 or any(int(x) != x or x < 1 for x in bins):
        raise InputError("StepOptions.coarse_bins", bins, "give three box counts >= 1, or () for none")
    b = jnp.asarray(bins, jnp.int32)
    k = jnp.clip(jnp.floor(jnp.mod(s, 1.0) * b).astype(jnp.int32), 0, b - 1)
    return (k[:, 0] * b[1] + k[:, 1]) * b[2] + k[:, 2], int(bins[0] * bins[1] * bins[2])


def coarse_matrix(c: Contacts, n_particles: int, agg, n_agg: int, eps_p, ct, dcn, n, E_free,
                  translation_cell_rows):
    """S_c = Z^T S Z (3A,3A): the eliminated operator S = A_ww - C E_free C^T on the rigid
    translations Z (3N,3A) of A aggregates of particles (agg (N,)).

    The Z^T A Z part is summed from each pair's damping (C_p = c_t I + (c_n - c_t) n n; a pair
    inside one aggregate cancels) and the regularising drag; Z^T C from 6 products of the
    operator's own cell coupling ``translation_cell_rows``. An empty aggregate keeps a unit diagonal.
    """
    A = n_agg
    ai = agg[jnp.minimum(c.i, n_particles - 1)]  # padded pairs carry zero coefficients
    aj = agg[jnp.minimum(c.j, n_particles - 1)]
    nn = n[:, None, :] * n[None, :, :]
    Cp = jnp.transpose(ct * jnp.eye(3, dtype=n.dtype)[:, :, None] + dcn * nn, (2, 0, 1))  # (P,3,3)
    keys = jnp.concatenate([ai * A + ai, aj * A + aj, ai * A + aj, aj * A + ai])
    blocks = jax.ops.segment_sum(jnp.concatenate([Cp, Cp, -Cp, -Cp]), keys, A * A)  # (A*A,3,3)
    Kc = jnp.transpose(blocks.reshape(A, A, 3, 3), (0, 2, 1, 3)).reshape(3 * A, 3 * A)
    drag = jax.ops.segment_sum(jnp.broadcast_to(eps_p, (n_particles,)), agg, A)
    count = jax.ops.segment_sum(jnp.ones(n_particles, n.dtype), agg, A)
    Kc = Kc + jnp.diag(jnp.repeat(drag + (count == 0), 3))
    eye6 = jnp.eye(6, dtype=n.dtype)
    F = jnp.stack([jax.ops.segment_sum(translation_cell_rows(eye6[m]).T, agg, A).reshape(3 * A)
                   for m in range(6)], axis=1)  # (3A, 6) Z^T C
    Kc = Kc - F @ E_free @ F.T
    return 0.5 * (Kc + Kc.T)


def coarse_translations(Kc, agg, n_agg: int):
    """Coarse correction r -> Z S_c^-1 Z^T r of the two-level preconditioner on the w rows (3,N)
    (S_c = :func:`coarse_matrix`, one dense Cholesky per step).

    M = B^-1 + Z S_c^-1 Z^T is symmetric positive definite, so CG keeps its guarantees; the coarse
    term removes the slow modes that block-Jacobi leaves, collective motion over many particles
    (the 20 um MLCC film: 555 -> 255 CG iterations per step, ``python -m jaxsinter.bench film``)."""
    A = n_agg
    L = jnp.linalg.cholesky(Kc)

    def apply(r):
        rc = jax.ops.segment_sum(r.T, agg, A).reshape(3 * A)
        y = jax.scipy.linalg.cho_solve((L, True), rc).reshape(A, 3)
        return y[agg].T

    return apply


def solve_rates(c: Contacts, b: Unknowns, x0: Unknowns, n_particles: int, L_ref, eps, free_mask,
                rotations: bool, tol, maxiter: int, fixed_iterations: int = 0, ends=None, aggregates=None):
    """Solve K u = b for the rates (differentiable through ``lax.custom_linear_solve``).

    The cell unknowns are eliminated exactly (:func:`make_particle_operator`); CG runs on the
    particles' Schur complement, so the cell rows hold to round-off at any ``tol``. The operator
    is symmetric, so reverse mode transposes the solve by solving again.
    """
    matvec = make_matvec(c, n_particles, L_ref, eps, free_mask, rotations)
    op = make_particle_operator(c, n_particles, L_ref, eps, free_mask, rotations, ends, aggregates)
    x0 = jax.tree_util.tree_map(lax.stop_gradient, x0)
    X0 = jnp.concatenate([x0.w, x0.spin]) if rotations else x0.w

    # one flat right-hand side: the transpose rule of custom_linear_solve needs every leaf of b
    # to carry a cotangent, which a constant leaf (the (3,0) spins without rotations, a cell
    # block that does not depend on the parameters) would not
    flat_b, unravel = ravel_pytree(b)

    def flat_matvec(v):
        return ravel_pytree(matvec(unravel(v)))[0]

    def solve(mv, rhs):
        rhs = unravel(rhs)
        X, info = pcg(op.apply, op.reduce_rhs(rhs), X0, op.precond, tol, maxiter, fixed_iterations,
                      norm_sq=op.norm_sq(rhs))
        return ravel_pytree(rigid_translation_exact(op.recover(X, rhs), rhs, eps[0]))[0], info

    x, info = lax.custom_linear_solve(flat_matvec, flat_b, solve, symmetric=True, has_aux=True)
    return unravel(x), info


def rigid_translation_exact(u: Unknowns, b: Unknowns, eps_particles):
    """u with its rigid translation set to that of the exact solution of K u = b.

    Pair forces cancel in the sum over particles, so summing the w rows of K u = b gives
    sum_i eps_i w_i = sum_i b_w,i exactly: the rigid translation, resisted only by the
    regularising drag, is fixed by this identity instead of by how far CG converged it (which
    would make it depend on the warm start).
    """
    shift = (jnp.sum(b.w, axis=1) - jnp.sum(eps_particles * u.w, axis=1)) / jnp.sum(eps_particles)
    return u._replace(w=u.w + shift[:, None])


def branch_vectors(s, H, i, j):
    """(3,P) x_j - x_i through the nearest periodic image, x = H s.

    jax-md's ``periodic_general`` displacement is not used here: its ``transform`` carries a
    custom JVP that passes fractional tangents through unscaled by the box (to give
    real-space forces from ``grad``), which makes forward-mode derivatives of positions wrong.
    ``space.periodic_displacement`` and ``space.raw_transform`` have exact derivatives.
    """
    ds = space.periodic_displacement(jnp.asarray(1.0, s.dtype), s[j] - s[i])
    return space.raw_transform(H, ds).T


def build_contacts(s, H, radii, idx, materials, pair_coeff, bending: bool = False):
    """Contact geometry and coefficients for the pairs of an OrderedSparse list.

    Args:
      s: (N,3) fractional positions; H: (3,3) cell (m); radii: (N,) (m);
      idx: (2,P) neighbour pairs, padding = N; materials: (N,) int;
      pair_coeff: function (mat_i, mat_j) -> (gamma_s, psi, eta, delta_ratio) per pair;
      bending: also the neck bending / twisting coefficients c_r, c_w (else None: no moments).
    """
    N = s.shape[0]
    valid = idx[0] < N
    i = jnp.where(valid, idx[0], 0)
    j = jnp.where(valid, idx[1], 0)
    l = branch_vectors(s, H, i, j)
    d_sq = dot3(l, l)
    d = jnp.sqrt(jnp.where(valid, d_sq, 1.0))
    n = jnp.where(valid, l / d, 0.0)
    R_i, R_j = radii[i], radii[j]
    delta = jnp.where(valid, R_i + R_j - d, -jnp.inf)
    active = valid & (delta > 0)
    R_star = contact.effective_radius(R_i, R_j)
    a_sq = jnp.where(active, contact.neck_radius_sq(R_star, jnp.where(active, delta, 0.0)), 0.0)
    gamma_s, psi, eta, ratio = pair_coeff(materials[i], materials[j])
    c_n = jnp.where(active, contact.normal_viscosity(a_sq, ratio), 0.0)
    c_t = jnp.where(active, contact.tangential_viscosity(a_sq, R_star, eta, ratio), 0.0)
    a = contact.neck_radius(a_sq, active)
    f_s = jnp.where(active, contact.sintering_force(a, R_star, gamma_s, psi), 0.0)
    delta = jnp.where(valid, delta, 0.0)
    c_r = c_w = None
    if bending:
        c_r = jnp.where(active, contact.bending_viscosity(a_sq, ratio), 0.0)
        c_w = jnp.where(active, contact.twisting_viscosity(c_t, a_sq), 0.0)
    return Contacts(i, j, valid, active, l, n, delta, R_i, R_j, R_star, a_sq, c_n, c_t, f_s, c_r, c_w)


def rhs(c: Contacts, n_particles: int, L_ref, volume, sigma_ext_voigt, free_mask, rotations: bool) -> Unknowns:
    """b = J^T (N_s n) + V sigma_ext (free cell components); sigma_ext tension-positive (Pa)."""
    b = contact_velocity_transpose(c.f_s * c.n, c, n_particles, L_ref, rotations)
    ext = volume * sigma_ext_voigt * jnp.array([1.0, 1, 1, 2, 2, 2]) / L_ref
    return b._replace(e=(b.e + ext) * free_mask)


def cell_stress(c: Contacts, g, volume):
    """Love-Weber stress sigma = -(1/V) sum_c f_c (x) l_c (Pa, tension positive), Voigt (6,).

    f_c = N n + T is the force on j from i: N = c_n delta_dot + N_s, T = -c_t g_t.
    """
    gn = dot3(g, c.n)
    N = -c.c_n * gn + c.f_s
    f = N * c.n - c.c_t * (g - gn * c.n)
    f = jnp.where(c.active, f, 0.0)
    S = -(f @ c.l.T) / volume
    S = 0.5 * (S + S.T)
    return jnp.stack([S[a, b] for (a, b) in _VOIGT_IJ])
