"""The fusion methods that need no learning (interp, Brovey, GS, HCS)."""
