"""Schema migrations of the PostgreSQL backend (`service.postgres`): numbered SQL files in ``postgres/``."""

__all__: list[str] = []
