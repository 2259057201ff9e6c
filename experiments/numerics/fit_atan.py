# The coefficients of chi_geometry::axis_angle's arctangent (`python3 fit_atan.py`, needs mpmath):
# P(s), s = x^2 in [0, tan(pi/8)^2], with atan(x) ~ x + x s P(s), by Chebyshev interpolation of
# g(s) = (atan(sqrt s) - sqrt s) / s^1.5 in 60-digit arithmetic, the coefficients rounded to
# double, then the worst relative error of x + x s P(s) against atan over a dense grid; the
# first degree below 1e-17 is printed with its coefficients.
import mpmath as mp
mp.mp.dps = 60
S = mp.tan(mp.pi/8)**2
def g(s):
    if s == 0: return mp.mpf(-1)/3
    x = mp.sqrt(s)
    return (mp.atan(x) - x) / (s*x)
def fit(n):
    # Chebyshev nodes on [0, S], degree n-1 interpolation, then monomial coefficients
    nodes = [S/2 * (1 - mp.cos(mp.pi*(k+mp.mpf(1)/2)/n)) for k in range(n)]
    vals = [g(t) for t in nodes]
    # solve Vandermonde at high precision
    A = mp.matrix([[t**j for j in range(n)] for t in nodes])
    c = mp.lu_solve(A, mp.matrix(vals))
    return [c[j] for j in range(n)]
def err(coefs):
    cd = [mp.mpf(float(c)) for c in coefs]
    worst = 0
    for i in range(1, 2001):
        x = mp.tan(mp.pi/8) * i / 2000
        s = x*x
        p = 0
        for c in reversed(cd): p = p*s + c
        approx = x + x*s*p
        e = abs(approx/mp.atan(x) - 1)
        worst = max(worst, e)
    return worst
for n in range(8, 14):
    c = fit(n)
    print(n, mp.nstr(err(c), 3))
    if err(c) < 1e-17:
        print([float(v) for v in c]); print([float(v).hex() for v in c])
        break
