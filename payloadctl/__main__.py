from .cli import run

if __name__ == "__main__":  # a spawned worker process imports this module as __mp_main__: no command there
    run()
