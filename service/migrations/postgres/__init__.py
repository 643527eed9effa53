"""The PostgreSQL schema as numbered SQL files (``0001_base.sql``, ...), applied in order by `service.postgres`."""

__all__: list[str] = []
