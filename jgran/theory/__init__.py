"""The paper's analytic results: the fixed-bed density ODE, the stability analysis of section III, Appendix B."""
