import pytest

from benchmarks.scripted.flights import GeneratorOptions, generate_flight, write_flight


@pytest.fixture(scope="session")
def flight_folder(tmp_path_factory, vehicle):
    """flight_folder(case, seed, **generator options) -> a flight-table folder, made once per session."""
    made = {}

    def make(case, seed=0, **kw):
        key = (case, seed, tuple(sorted(kw.items())))
        if key not in made:
            flight = generate_flight(case, seed, vehicle, GeneratorOptions(**kw))
            folder = tmp_path_factory.mktemp("flights") / f"{case}_{seed}"
            write_flight(folder, flight)
            made[key] = (folder, flight.truth)
        return made[key]

    return make
