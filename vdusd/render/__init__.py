"""Preview rendering: a numpy rasteriser, image files, contact sheets, stage renders."""
