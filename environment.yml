# Conda environment for ssprisk (tested versions; see ENVIRONMENT.md).
# dccp and nbval come from PyPI; everything else from conda-forge.
name: ssprisk
channels:
  - conda-forge
dependencies:
  - python=3.11
  - numpy=2.4
  - scipy=1.17
  - pandas=3.1
  - matplotlib=3.11
  - tqdm=4.70
  - pyamg=5.4
  - numba=0.68
  - clarabel=0.11
  - scs=3.3
  - highspy=1.16
  - pytest=9.0
  - hypothesis=6.155
  - ipykernel=7.4
  - nbclient=0.11
  - nbformat=5.11
  - ruff=0.17
  - pip
  - pip:
      - cvxpy==1.9.3
      - dccp==1.1.1
      - nbval==0.11.0
      - stormpy>=2.0,<3
      - gymnasium>=1.0,<2
      - -e .
