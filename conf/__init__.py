"""The app's Hydra configs. A wheel carries this folder as the package src.conf (Hydra needs this file to read it
as pkg://src.conf: src/config/location.py); a checkout reads the folder itself."""
