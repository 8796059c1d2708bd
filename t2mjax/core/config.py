"""The dict round trip every component config shares; the dicts go into a bundle's manifest.json."""

import dataclasses


class DictConfig:
    """Mixin for frozen dataclass configs: to_dict(), and from_dict() that rejects fields it does not know."""

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values):
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {unknown} (known: {sorted(known)})")
        return cls(**values)
