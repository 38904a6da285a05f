"""Small synthetic inputs with known answers, for tests and benchmarks (not the product).

- :mod:`data_tools.synthetic.colon`: a tube colon with polyps, its patches and cut OC views
  (scoring and registration).
- :mod:`data_tools.synthetic.scenes`: textured planes and bumpy meshes seen by a moving
  camera (plane sweep, tracking, fusion).
- :mod:`data_tools.synthetic.torus_ct`: a CT volume of a torus colon whose wall, polyp and
  fold are known analytically (the CTC stage).
- :mod:`data_tools.synthetic.result_dir`: a small well-formed result folder (the viewer).
"""
