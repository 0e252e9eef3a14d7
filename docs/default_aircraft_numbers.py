"""Regenerates the numbers in docs/default_aircraft.md (hover RPM, cruise trims, static margin)."""

import jax
import jax.numpy as jnp
import scipy.optimize

import vtol_aero


def main():
    m = vtol_aero.LowFidelityModel("default")
    weight = m.aircraft.weight

    def hover_lift(rpm):
        return float(m.evaluate(speed=0.0, rpm={"hover": rpm}).force_wind[0])

    rpm = scipy.optimize.brentq(lambda r: hover_lift(r) - weight, 1000.0, 5000.0)
    hover = m.evaluate(speed=0.0, rpm={"hover": rpm})
    print(f"hover: {rpm:.0f} RPM, {float(hover.power):.0f} W, "
          f"{float(hover.rotors.thrust[0]):.1f} N per rotor, va {float(hover.rotors.va[0]):.2f} "
          f"m/s; at 5000 RPM {hover_lift(5000.0) / 4:.1f} N per rotor")
    for speed in (30.0, 35.0, 40.0, 45.0):
        def point(x, speed=speed):
            alpha, krpm, elevator = x
            return m.evaluate(speed=speed, alpha_deg=alpha, rpm={"tilt": 1000 * krpm},
                              deflect_deg={"elevator": elevator})

        def residual(x, point=point):
            loads = point(x)
            lift, drag, _ = (float(v) for v in loads.force_wind)
            return [(lift - weight) / weight, drag / weight, float(loads.moment_body[1]) / weight]

        sol = scipy.optimize.root(residual, [2.0, 7.0, 0.0])
        loads = point(sol.x)
        print(f"cruise {speed:.0f} m/s: alpha {sol.x[0]:.2f} deg, {1000 * sol.x[1]:.0f} RPM, "
              f"elevator {sol.x[2]:.2f} deg, CL {float(loads.coefficients[0]):.3f}, "
              f"power {float(loads.power):.0f} W")

    def coeffs(alpha):
        c = m(m.operating_point(speed=30.0)._replace(alpha=alpha)).coefficients
        return jnp.stack([c[0], c[4]])

    d_cl, d_cm = jax.jit(jax.jacfwd(coeffs))(0.03)
    print(f"CL_alpha {float(d_cl):.3f} /rad, Cm_alpha {float(d_cm):.3f} /rad, "
          f"static margin {float(-d_cm / d_cl):.3f}")


if __name__ == "__main__":
    main()
