"""Wall geometry: infinite lines given by a point and a unit normal pointing into the domain.

``span(a, b)`` is the distance from wall a to wall b measured along a's normal (for two
parallel walls facing each other: the width or height of the specimen between them).
"""
from numba import njit


@njit(cache=True, error_model="numpy")
def span(wpoint, wnormal, a, b):
    return (wpoint[b, 0] - wpoint[a, 0]) * wnormal[a, 0] + (wpoint[b, 1] - wpoint[a, 1]) * wnormal[a, 1]
