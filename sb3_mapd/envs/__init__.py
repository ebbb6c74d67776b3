"""PettingZoo environments of sb3_mapd and their SuperSuit vectorisation."""
