"""Stunt Double batch bakes: many shots and whole mocap libraries, locally or on a Dask cluster (issue 14).

``stunt-double batch MANIFEST`` (``stunt_double_batch.cli``) reads a TOML
manifest (``manifest``), hashes every job (``hashing``), runs the changed ones
on Dask (``engine``), each in its own Blender process (``task`` starting
``blender -b ... -c stunt_double simulate`` or ``blender_task.py`` on the pip
``bpy`` module), and writes per-job JSON records, ``summary.csv`` and a
self-contained ``summary.html`` (``report``).

This package never imports bpy and is not part of the extension zips.
"""
