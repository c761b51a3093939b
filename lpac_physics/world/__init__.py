"""The importance field: grids, Gaussian features and loaders."""

from lpac_physics.world.field import ColumnMoments, ImportanceField
from lpac_physics.world.gaussian import GaussianFeatures, features_at, random_features, rasterize

__all__ = [
    "ColumnMoments",
    "GaussianFeatures",
    "ImportanceField",
    "features_at",
    "random_features",
    "rasterize",
]
