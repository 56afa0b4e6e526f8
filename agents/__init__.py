"""Learned policies of carshare-env (installed as ``carshare_agents``): SB3 training lives here."""
