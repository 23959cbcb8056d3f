"""The Parhami-McMeeking sintering contact law (docs/physics.md §1; seed eqs. 1-3).

Two spheres of radii R_i, R_j at centre distance d, indentation delta = R_i + R_j - d:

  R* = R_i R_j / (R_i + R_j),   a^2 = 4 R* delta                      (neck radius)
  N  = pi a^4 / (8 Delta_b) * d(delta)/dt
       - pi gamma_s [ 8 R* (1 - cos(psi/2)) + a sin(psi/2) ]          (normal, compressive > 0)
  T  = - eta pi a^2 R*^2 / (2 Delta_b) * du/dt                        (tangential)

Optional neck moments (not in Parhami-McMeeking; ``StepOptions.neck_bending``), from the same
thin-neck analysis applied to a relative rotation rate omega = omega_j - omega_i of the grains:

  M_bend  = - pi a^6 / (96 Delta_b) * omega_t    (bending: a normal approach rate omega_t x
            across the neck; grain-boundary diffusion with laplacian(sigma) = (approach rate) /
            Delta_b and sigma = 0 at r = a gives sigma = omega r cos(theta) (r^2 - a^2) / (8 Delta_b),
            whose moment is the above; the same steps with a uniform rate give pi a^4 / (8 Delta_b))
  M_twist = - (c_t a^2 / 2) * omega_n            (twisting: the tangential traction c_t / (pi a^2)
            per unit slip rate of the PM shear term, integrated over the slip omega_n r)

All functions here are small, pure and elementwise over contacts, so they lift over
neighbour pairs with plain broadcasting. Inactive or padded pairs must be masked
*before* any sqrt (double-where), which :func:`neck_radius` does.
"""
from __future__ import annotations

import jax.numpy as jnp


def effective_radius(R_i, R_j):
    """R* = R_i R_j / (R_i + R_j) (m)."""
    return R_i * R_j / (R_i + R_j)


def neck_radius_sq(R_star, delta):
    """a^2 = 4 R* max(delta, 0) (m^2); zero for separated pairs."""
    return 4.0 * R_star * jnp.maximum(delta, 0.0)


def neck_radius(a_sq, active):
    """a = sqrt(a^2) (m), with a safe gradient (0 where not active)."""
    safe = jnp.where(active, a_sq, 1.0)
    return jnp.where(active, jnp.sqrt(safe), 0.0)


def normal_viscosity(a_sq, delta_b):
    """Normal damping coefficient c_n = pi a^4 / (8 Delta_b) (N s / m); Delta_b in m^6 J^-1 s^-1
    (or a dimensionless ratio when velocities are per unit reduced time)."""
    return jnp.pi * a_sq**2 / (8.0 * delta_b)


def tangential_viscosity(a_sq, R_star, eta, delta_b):
    """Tangential damping coefficient c_t = eta pi a^2 R*^2 / (2 Delta_b) (N s / m)."""
    return eta * jnp.pi * a_sq * R_star**2 / (2.0 * delta_b)


def bending_viscosity(a_sq, delta_b):
    """Neck bending coefficient c_r = pi a^6 / (96 Delta_b) (N m s), moment per unit relative
    rotation rate about an axis in the neck plane (module docstring)."""
    return jnp.pi * a_sq**3 / (96.0 * delta_b)


def twisting_viscosity(c_t, a_sq):
    """Neck twisting coefficient c_w = c_t a^2 / 2 (N m s), moment per unit relative rotation rate
    about the contact normal, from the tangential coefficient c_t (N s / m) spread over the neck."""
    return 0.5 * c_t * a_sq


def sintering_force(a, R_star, gamma_s, psi):
    """Sintering (driving) term of N: -pi gamma_s [8 R* (1 - cos(psi/2)) + a sin(psi/2)] (N, tensile < 0)."""
    return -jnp.pi * gamma_s * (8.0 * R_star * (1.0 - jnp.cos(psi / 2.0)) + a * jnp.sin(psi / 2.0))


def normal_force(delta_dot, a_sq, R_star, gamma_s, psi, delta_b, active):
    """Total normal force N (N, compressive > 0) for indentation rate delta_dot (m/s)."""
    a = neck_radius(a_sq, active)
    n = normal_viscosity(a_sq, delta_b) * delta_dot + sintering_force(a, R_star, gamma_s, psi)
    return jnp.where(active, n, 0.0)


def tangential_force(u_dot, a_sq, R_star, eta, delta_b, active):
    """Tangential force T = -c_t u_dot (N), u_dot (..., 3) tangential relative velocity (m/s)."""
    c_t = tangential_viscosity(a_sq, R_star, eta, delta_b)
    return jnp.where(active[..., None], -c_t[..., None] * u_dot, 0.0)
