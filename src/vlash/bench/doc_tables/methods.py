"""The equal-terms study (`vlash bench delays --study`, docs/benchmarks/methods.md)."""

from vlash.bench import methods_report
from vlash.bench.doc_tables import Table

TABLES = (
    Table("methods_study", ("bench_methods.json",), methods_report.tables),
    Table("methods_absolute_tasks", ("bench_methods.json",), methods_report.absolute_tasks),
)
