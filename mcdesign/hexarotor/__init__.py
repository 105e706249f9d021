"""Tilted hexarotor with the zero-moment-direction controller (Michieletto, Cenedese, Zaccarian, Franchi,
"Hierarchical nonlinear control for multi-rotor asymptotic stabilization based on zero-moment direction")."""
