"""The Hydra configs, a package so that an installed wheel carries them (Hydra loads them as pkg://src.conf)."""
