# BoofCV's asymmetric circle grid (the photos in src/circlecal/data/boofcv-circle-asym):
# 5 rows of 4 circles, 20 mm across, on a 30 mm cell (OpenCV's asymmetric layout)
name: boofcv-asym-4x5
grid: {rows: 5, cols: 4, spacing: 30, radius: 10, layout: asymmetric}
