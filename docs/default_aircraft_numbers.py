"""Regenerates the numbers in docs/default_aircraft.md (hover RPM, cruise trims, static margin)."""
import numpy as np, scipy.optimize as so, jax
import vtol_aero as va
m = va.LowFidelityModel("default"); W = m.aircraft.weight
lift = lambda r: float(m.evaluate(speed=0.0, rpm={"hover": r}).force_wind[0])
r = so.brentq(lambda r: lift(r)-W, 1000, 5000); L = m.evaluate(speed=0.0, rpm={"hover": r})
print("hover rpm", r, "power", float(L.power), "T each", float(L.rotors.thrust[0]), "T5000", lift(5000)/4, "va", float(L.rotors.va[0]))
for V in [30, 35, 40, 45]:
    def res(x):
        a, k, de = x
        L = m.evaluate(speed=V, alpha_deg=a, rpm={"tilt":k*1000}, deflect_deg={"elevator":de})
        return [float(L.force_wind[0]-W)/W, float(L.force_wind[1])/W, float(L.moment_body[1])/W]
    s = so.root(res, [2,7,0]); a,k,de = s.x
    L = m.evaluate(speed=V, alpha_deg=a, rpm={"tilt":k*1000}, deflect_deg={"elevator":de})
    print(V, "alpha %.2f rpm %.0f elev %.2f power %.0f CL %.3f T %.2f" % (a, k*1000, de, float(L.power), float(L.coefficients[0]), float(L.rotors.thrust[-1])))
def coeffs(al):
    op = m.operating_point(speed=30.0)._replace(alpha=al); c = m(op).coefficients; return jax.numpy.stack([c[0], c[4]])
d = jax.jit(jax.jacfwd(coeffs))(0.03); print("CLa", float(d[0]), "Cma", float(d[1]), "SM", float(-d[1]/d[0]))
