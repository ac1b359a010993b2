"""Surface data: points and normals on a body, augmented along the normals, written as resumable datasets."""
