"""Discretisation without physics: Q1/P0 elements, quadrature, geometry, function spaces,
compiled assembly, boundary integrals, probes, the Taylor test."""
