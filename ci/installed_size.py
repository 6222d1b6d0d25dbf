"""The bytes that the distributions installed in this environment occupy, less pip's and setuptools' own:
what `pip install ./runtime` adds to a fresh virtual environment. Prints one line per distribution, largest
first, and the total in MB (10^6 bytes)."""

from importlib.metadata import distributions

sizes = {}
for dist in distributions():
    name = dist.metadata["Name"]
    if name.lower() in ("pip", "setuptools"):
        continue
    paths = [dist.locate_file(file) for file in dist.files or []]
    sizes[name] = sum(path.stat().st_size for path in paths if path.is_file())
for name, size in sorted(sizes.items(), key=lambda item: -item[1]):
    print(f"{size / 1e6:8.1f} MB  {name}")
print(f"{sum(sizes.values()) / 1e6:8.1f} MB  in all ({len(sizes)} distributions)")
