"""The Racer-5 MJCF files, shipped with the package as ``racer5.assets``."""
